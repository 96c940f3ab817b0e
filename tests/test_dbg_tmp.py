from conftest import make_cfg
from wmr_exp.engine import Scenario, simulate
from wmr_exp.batch import simulate_batch

def test_a():
    scs = [Scenario.from_config(make_cfg("sim=sampled", "controller=pd", "sim.T=1", f"controller.kp=[{k},{k}]")) for k in (2, 5, 9)]
    for sc, b in zip(scs, simulate_batch(scs)):
        assert b.signals.tobytes() == simulate(sc).signals.tobytes()

def test_b():
    sc = Scenario.from_config(make_cfg("controller=actor_critic_plus", "controller.forgetting=2.0", "controller.Wa0=null"))
    r = simulate(sc)
    print("RESULT", r.status, r.reason, r.steps)
    assert r.ok
