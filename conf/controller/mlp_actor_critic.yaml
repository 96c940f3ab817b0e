# Torch MLP critic V̂(e) = ‖φ(e) − φ(0)‖² and actor τ̂_o(e) = ψ(e) − ψ(0) trained online at the
# control rate from the HJB residual (autograd), with Bellman-error extrapolation at states
# sampled in a box around the visited error region; same kinematic law, DO, feedforward and
# probing as the paper's controller.  A digital controller: always runs sampled at 1/sim.dt.
defaults:
  - /schema/mlp_actor_critic@_here_
  - _self_
name: mlp_actor_critic
