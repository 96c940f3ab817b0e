# The paper's polynomial actor-critic (same law, same Table 3 gains and Γ(0)) with the remedies
# that make it reach the optimum W* on the paper scenario (README, "Learners that reach the optimum"):
#   * Bellman-error extrapolation: the HJB residual is also evaluated on a 5×5 grid of
#     e_η ∈ [−1, 1]² (the model g is known) and drives Ŵc and Γ, normalized like the critic,
#     with total gain 5 (split over the 25 points); this keeps the critic persistently excited
#     after the probing signal ends;
#   * forgetting 2 1/s on Γ, faded out as ‖Γ‖_F approaches 1e4, so Γ does not collapse;
#   * the actor starts at the critic (Wa0: null) instead of 0, so the regressor is informative
#     from t = 0.
# Measured (20 s, continuous): ‖Ŵc − W*‖/‖W*‖ < 4% at 5 s and < 1e-4 from 10 s on.
defaults:
  - /schema/actor_critic@_here_
  - _self_
name: actor_critic_plus
Wa0: null
forgetting: 2.0
gamma_max: 1.0e4
reset_below: 0.0
extrapolation:
  n: 5
  extent: 1.0
  gain: 5.0
