# Time-varying reference velocities v_r(t) = v_r + a_v sin(omega_v t), w_r(t) = w_r + a_w sin(omega_w t);
# refused unless v_r > |a_v| (the kinematic law needs v_r(t) > 0).
defaults:
  - /schema/trajectory@_here_
  - _self_
name: varying
v_r: 0.5  # mean speed [m/s]
w_r: 0.4  # mean turn rate [rad/s]
a_v: 0.2  # [m/s]
omega_v: 0.5  # [rad/s]
a_w: 0.3  # [rad/s]
omega_w: 0.3  # [rad/s]
q_d0: [0.0, 0.0, 0.0]
