# The robot carries a load: true mass and inertia = Table 1 × payload.{m, I}; with
# payload.known=false (default) the controller's model is the unloaded robot.
defaults:
  - /schema/plant@_here_
  - _self_
name: payload
payload:
  m: 1.5
  I: 1.8
  known: false
