"""The paper's published numbers (Tables IV and V) and the Table V rig's masses, for the
side-by-side tables of the report."""

#: The paper's Table IV (co-simulation), for the side-by-side tables.
PAPER_TABLE4 = {
    "settling_ms": {"mean": 24.72, "max": 33.70, "min": 16.22, "std": 4.69},
    "ess_um": [{"mean": 2.7876, "max": 39.5874, "min": 0.0091, "std": 4.5693},
               {"mean": 3.1355, "max": 64.8370, "min": 0.0430, "std": 6.6044},
               {"mean": 2.8405, "max": 66.3772, "min": 0.0013, "std": 5.7871}],
}
#: The paper's Table V (hardware, one actuator).
PAPER_TABLE5 = {
    "nominal": {"settling_ms": {"mean": 16.8950, "max": 27.1680, "min": 11.3760, "std": 3.4936},
                "ess_um": {"mean": 3.0574, "max": 14.0397, "min": 0.0187, "std": 2.8496}},
    "perturbed": {"settling_ms": {"mean": 18.1493, "max": 42.8640, "min": 11.7120,
                                  "std": 4.7572},
                  "ess_um": {"mean": 5.2391, "max": 20.8269, "min": 0.0109, "std": 4.2609}},
}
#: Moving masses of the Table V rig (paper section VI).
NOMINAL_MASS_KG = 24.55e-3
PERTURBED_MASS_KG = 52.45e-3
#: Ticks logged after each new target on the rig (paper: 2047 ticks, 98.26 ms).
TABLE5_LOG_TICKS = 2047
