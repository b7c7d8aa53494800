from sim.gls.flow import main

main()
