# A sum of profiles configured in one place: τ_d = Σ profiles; each keeps its own fields.
#   python -m wmr_exp disturbance=sum 'disturbance.profiles=[paper,step,random]' disturbance.step.t_on=8
defaults:
  - /schema/disturbance@_here_
  - _self_
name: sum
profiles: [paper, step]
