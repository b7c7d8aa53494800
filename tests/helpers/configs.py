"""The configurations the equality runs sweep, beside the simulation preset: each exercises a
different part of the generator (observer form, channel count, table sizes, widths,
feed-forward)."""

from gen.config import preset

SWEEP = {
    "experiment": preset("experiment"),
    "printed": preset("simulation", observer_form="printed", name="printed"),
    "one_channel": preset("experiment", channels=1, name="one_channel"),
    "five_channels": preset("simulation", channels=5, name="five_channels"),
    "small_tables": preset("simulation", cycloid_lut_bits=7, fal_addr_bits=5, tf_segments=8,
                           name="small_tables"),
    "narrow": preset("simulation", state_frac_bits=14, data_bits=22, coef_bits=14,
                     u_frac_bits=8, gamma_frac_bits=12, phase_frac_bits=20, name="narrow"),
    "wide_feedforward": preset("simulation", state_frac_bits=26, data_bits=34, coef_bits=25,
                               feedforward=True, fal_p_xmax_counts=4096, name="wide_ff"),
}
