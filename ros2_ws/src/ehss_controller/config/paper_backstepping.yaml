# Paper-faithful adaptive backstepping (most literal reading of eqs. 3.6-3.10, 3.16, 3.8, Table 2 lambda).
# WARNING: at the 1 kHz control rate this drives the valve bang-bang between the current limits, and
# with SI regressor units the adaptation (gamma1 = 1e-10) diverges; see docs/paper-notes.md.
/**:
  ros__parameters:
    controller: backstepping
    backstepping:
      lambda: 13.5585
      gamma1: 1.0e-10
      k_sigma: 50.0
      d_max: 0.1
      F_max: 10.0
      epsilon: 0.001
      sign_mode: 1
      fmax_mode: 0
      adapt_mode: 0
      phi_scale: 0
      bracket: 0
