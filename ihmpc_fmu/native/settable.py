"""What a native controller FMU lets a host set before initialization; every other parameter is
structural (built in).  Apart from :mod:`.fmu` so that a host can tell without importing the
controller library."""

SETTABLE = ("start_mode", "u_min", "u_max", "du_max", "mu", "acc_max", "k_theta", "k_theta_dot", "v_swing", "E_ref",
            "E_raise_max", "catch_angle", "catch_rate", "fall_angle", "velocity_cutoff", "max_bad_samples")
