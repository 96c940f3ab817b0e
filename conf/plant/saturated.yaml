# Table 1 with wheel torque limits |τ_i| ≤ tau_max [N m]: the applied torque (signals
# tau_applied_*) is the clipped command (tau_*); metrics report saturated_fraction.  The
# observer (18) integrates the applied torque (the limit is a known actuator property; fed the
# unclipped command, d̂ winds up).  1.5 N m clips the paper run's initial transient (peak 3.6).
defaults:
  - /schema/plant@_here_
  - _self_
name: saturated
tau_max: 1.5
