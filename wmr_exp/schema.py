"""Structured-config schemas (dataclasses in Hydra's ConfigStore).

Every option file in ``conf/<group>/`` extends one of these, so a wrong type
(``plant.m=abc``), an unknown key (``controller.kc2=1``) or an unknown enum value fails at
compose time with Hydra's own message.  Key names follow the paper's symbols.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum
from typing import Any, Dict, List, Optional

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING


class InputMatrix(Enum):
    paper = "paper"
    textbook = "textbook"


class PlantModel(Enum):
    reduced = "reduced"
    lagrangian = "lagrangian"


class Profile(Enum):
    paper = "paper"
    none = "none"
    step = "step"
    bias = "bias"
    random = "random"
    impulse = "impulse"
    fast = "fast"


class TrajectoryName(Enum):
    circle = "circle"
    line = "line"
    sinusoid = "sinusoid"
    figure8 = "figure8"
    varying = "varying"


class ControllerKind(Enum):
    none = "none"
    pd = "pd"
    actor_critic = "actor_critic"
    lqr = "lqr"
    mlp = "mlp"


class Activation(Enum):
    tanh = "tanh"
    softplus = "softplus"
    silu = "silu"
    elu = "elu"
    gelu = "gelu"


class Mode(Enum):
    continuous = "continuous"
    sampled = "sampled"


# ---- plant --------------------------------------------------------------------------------------
@dataclass
class MismatchConf:
    """True parameter = nominal parameter × factor (the controller only knows the nominal)."""

    m: float = 1.0
    I: float = 1.0  # noqa: E741
    b: float = 1.0
    r: float = 1.0


@dataclass
class PayloadConf:
    """A carried load: true m, I = nominal × factor; ``known``: the controller's model includes it."""

    m: float = 1.0
    I: float = 1.0  # noqa: E741
    known: bool = False


@dataclass
class NoiseConf:
    """Seeded white measurement noise (standard deviations) on the measured pose and velocity,
    drawn per control tick (needs sim=sampled; see wmr_exp/noise.py)."""

    pose: float = 0.0
    velocity: float = 0.0


@dataclass
class PlantConf:
    name: str = "paper"
    m: float = 4.5  # mass [kg] (Table 1)
    I: float = 2.7  # noqa: E741  inertia [kg m^2]
    b: float = 0.1  # distance from the mass centre to each wheel [m]
    r: float = 0.05  # wheel radius [m]
    input_matrix: InputMatrix = InputMatrix.paper
    model: PlantModel = PlantModel.reduced
    baumgarte: float = 0.0  # lagrangian: Baumgarte rate α of the constraint [1/s]; 0: the paper's λ
    tau_max: Optional[float] = None  # wheel torque limit [N m]; null: none
    mismatch: MismatchConf = field(default_factory=MismatchConf)
    payload: PayloadConf = field(default_factory=PayloadConf)
    noise: NoiseConf = field(default_factory=NoiseConf)


# ---- disturbance --------------------------------------------------------------------------------
@dataclass
class PaperDist:
    scale: float = 1.0  # multiplies both amplitudes of Eq. (36)
    carrier: float = 1.0  # carrier frequency of (36) [rad/s]
    envelope: float = 0.2  # envelope frequency of (36) [rad/s]
    t_on: float = 0.0  # active for t_on ≤ t < t_off [s]
    t_off: Optional[float] = None  # null: never switched off


@dataclass
class ConstantDist:
    amplitude: List[float] = field(default_factory=lambda: [0.3, 0.2])  # [N m] per wheel


@dataclass
class StepDist:
    amplitude: List[float] = field(default_factory=lambda: [0.3, 0.2])
    t_on: float = 5.0  # [s]
    t_off: Optional[float] = None  # null: stays on


@dataclass
class RandomDist:
    amplitude: List[float] = field(default_factory=lambda: [0.2, 0.2])  # RMS per wheel [N m]
    cutoff: float = 0.5  # highest frequency [Hz]
    n_modes: int = 16
    t_on: float = 0.0
    t_off: Optional[float] = None


@dataclass
class ImpulseDist:
    amplitude: List[float] = field(default_factory=lambda: [2.0, -2.0])
    t_on: float = 8.0
    width: float = 0.05


@dataclass
class FastDist:
    amplitude: List[float] = field(default_factory=lambda: [0.3, 0.2])
    frequency: float = 5.0  # [Hz]
    t_on: float = 0.0
    t_off: Optional[float] = None


@dataclass
class DisturbanceConf:
    name: str = "paper"
    # τ_d is the sum of these profiles; each one's fields are below.
    profiles: List[Profile] = field(default_factory=lambda: [Profile.paper])
    paper: PaperDist = field(default_factory=PaperDist)
    bias: ConstantDist = field(default_factory=ConstantDist)
    step: StepDist = field(default_factory=StepDist)
    random: RandomDist = field(default_factory=RandomDist)
    impulse: ImpulseDist = field(default_factory=ImpulseDist)
    fast: FastDist = field(default_factory=FastDist)


# ---- trajectory ---------------------------------------------------------------------------------
@dataclass
class TrajectoryConf:
    name: TrajectoryName = TrajectoryName.circle
    v_r: float = 0.5  # [m/s]
    w_r: float = 0.4  # [rad/s]
    q_d0: List[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])  # ERRATA: not in the paper
    size: float = 2.0  # figure8: half-width a [m]
    period: float = 40.0  # figure8: period [s]
    amplitude: float = 0.5  # sinusoid: heading amplitude [rad]
    omega: float = 0.5  # sinusoid: heading frequency [rad/s]
    a_v: float = 0.2  # varying: v_r amplitude [m/s]
    omega_v: float = 0.5  # [rad/s]
    a_w: float = 0.3  # varying: w_r amplitude [rad/s]
    omega_w: float = 0.3  # [rad/s]


# ---- controllers ----------------------------------------------------------------------------------
@dataclass
class HierarchicalConf:
    """Kinematic law (15) + disturbance observer (18) + feedforward (24) + an optimal term."""

    name: str = MISSING
    kind: ControllerKind = MISSING
    c1: float = 2.0
    c2: float = 4.0
    c3: float = 5.0
    observer: bool = True
    xi: List[float] = field(default_factory=lambda: [10.0, 10.0])  # Ξ = diag(xi)
    feedforward: bool = True
    exploration: bool = True  # probing signal (37)
    t_explore: float = 2.0  # exploration only for t < t_explore [s]
    # List[Any] rows: OmegaConf does not convert ints inside nested lists, so List[List[float]]
    # would refuse controller.Q=[[10,0],[0,10]]; validate.py checks shape, numbers and Q, R ≻ 0.
    Q: List[Any] = field(default_factory=lambda: [[5.0, 0.0], [0.0, 5.0]])
    R: List[Any] = field(default_factory=lambda: [[1.0, 0.0], [0.0, 1.0]])


@dataclass
class ExtrapolationConf:
    """Bellman-error extrapolation on an n×n grid of e_η ∈ [−extent, extent]² (n = 0: off)."""

    n: int = 0
    extent: float = 1.0
    gain: float = 1.0


@dataclass
class ActorCriticConf(HierarchicalConf):
    kind: ControllerKind = ControllerKind.actor_critic
    kc: float = 10.0
    ka1: float = 50.0
    ka2: float = 20.0
    sigma: float = 0.005
    kappa: float = 2000.0  # Γ(0) = κ I
    Wc0: List[float] = field(default_factory=lambda: [10.0, 1.0, 20.0])
    Wa0: Optional[List[float]] = field(default_factory=lambda: [0.0, 0.0, 0.0])  # null: Ŵa(0) = Ŵc(0)
    freeze: bool = False  # learner frozen at its initial weights
    forgetting: float = 0.0  # β [1/s]
    gamma_max: float = 1.0e4  # bound on ‖Γ‖_F for forgetting
    reset_below: float = 0.0  # covariance resetting: Γ ← Γ(0) when λ_min(Γ) < this (0: off)
    extrapolation: ExtrapolationConf = field(default_factory=ExtrapolationConf)


@dataclass
class CriticNetConf:
    """φ of the critic V̂(e) = ‖φ(e) − φ(0)‖²: `depth` hidden layers of `width`, `features` outputs."""

    depth: int = 2
    width: int = 32
    features: int = 8


@dataclass
class ActorNetConf:
    """ψ of the actor τ̂_o(e) = ψ(e) − ψ(0): `depth` hidden layers of `width`."""

    depth: int = 2
    width: int = 32


@dataclass
class SampledExtrapolationConf:
    """Bellman-error extrapolation at `n` error states drawn uniformly (seeded) from the box
    |e_i| ≤ extent_i at every learning step (n = 0: the live state only)."""

    n: int = 64
    extent: List[float] = field(default_factory=lambda: [2.5, 2.5])
    # > 0: at every tick the box grows to hold follow·|e_i| of the live error (it never shrinks),
    # so the networks are trained where the robot is (README: over 64 seeds it halves the seeds
    # that fail to track); 0: the box stays at extent
    follow: float = 1.5


@dataclass
class MLPConf(HierarchicalConf):
    """Torch MLP critic and actor trained online from the HJB residual (wmr_exp/mlp.py)."""

    kind: ControllerKind = ControllerKind.mlp
    critic: CriticNetConf = field(default_factory=CriticNetConf)
    actor: ActorNetConf = field(default_factory=ActorNetConf)
    activation: Activation = Activation.tanh
    # Adam step sizes; twice those without the warm-up below, which the warm-up makes safe
    # (README: over 64 seeds 4.0e-2/2.0e-2 beat 2.0e-2/1.0e-2; 8.0e-2/4.0e-2 began to fail)
    lr_critic: float = 4.0e-2
    lr_actor: float = 2.0e-2
    lr_halving: float = 0.0  # step sizes lr/(1 + k/lr_halving) after k steps (0: constant)
    # and × min(1, k/lr_warmup) in step k = 1, 2, ... (0: none); over 64 seeds of the paper
    # scenario it cut the seeds more than 0.1 m off the reference from 10 to 1 (README)
    lr_warmup: int = 100
    updates: int = 1  # critic + actor gradient steps per control tick
    extrapolation: SampledExtrapolationConf = field(default_factory=SampledExtrapolationConf)
    # Warm start before t = 0: critic fitted to the quadratic prior with these weights on
    # [e_v², e_v e_w, e_w²] (the paper's Ŵc(0)) and the actor to its greedy policy, by
    # `prior_steps` Adam steps on the extrapolation box; null: the seeded random weights.
    prior: Optional[List[float]] = field(default_factory=lambda: [10.0, 1.0, 20.0])
    prior_steps: int = 300
    freeze: bool = False  # learner frozen after the warm start


@dataclass
class PDConf(HierarchicalConf):
    kind: ControllerKind = ControllerKind.pd
    observer: bool = False
    feedforward: bool = False
    exploration: bool = False
    kp: List[float] = field(default_factory=lambda: [5.0, 5.0])  # [1/s]
    kd: List[float] = field(default_factory=lambda: [0.1, 0.1])  # [-]
    t_filter: float = 0.01  # derivative filter time constant [s]


@dataclass
class LQRConf(HierarchicalConf):
    kind: ControllerKind = ControllerKind.lqr
    exploration: bool = False


# ---- simulation and logging -----------------------------------------------------------------------
@dataclass
class SimConf:
    mode: Mode = Mode.continuous
    T: float = 20.0  # horizon [s]
    dt: float = 0.005  # control period (sampled) and output period (both modes) [s]
    # Rodas4 local tolerance.  Paper run, final weights against Radau at 1e-11: 1.5e-6 at this
    # default, 1.5e-7 at 1e-8, as LSODA's at 1e-8 (benchmarks/bench_engine.py --truth)
    rtol: float = 1.0e-7
    atol: float = 1.0e-10
    h_min: float = 1.0e-13  # the integrator gives up (diverged) below this step [s]
    max_steps: int = 20_000_000
    bound: float = 1.0e6  # any |state| above this is divergence
    q0: List[float] = field(default_factory=lambda: [1.0, 1.0, math.pi / 6])
    # seeded uniform perturbation of q0 in ±q0_spread per entry [m, m, rad]; 0: q0 exactly
    q0_spread: List[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    eta0: List[float] = field(default_factory=lambda: [0.0, 0.0])


@dataclass
class LoggingConf:
    mcap: bool = True  # signals.mcap (every signal, Foxglove-ready; see mcap_log.py)
    decimation: int = 1  # log every n-th control sample
    timeseries: bool = True  # timeseries.parquet with every signal
    # signals.mcap: one zstd chunk per `chunk` seconds of simulated time, flushed to the OS as soon
    # as the engine produces it (a killed run loses at most the chunk in progress); 2 s: each chunk
    # costs ~0.5 ms beyond its messages, and a paper run with the file took 1.54-1.66x the run
    # without it against 1.70-1.88x with 1 s chunks (interleaved)
    chunk: float = 2.0
    background: bool = True  # format and compress chunk k on a worker thread while k+1 is computed
    fsync: bool = False  # also fsync each chunk (survives power loss, not only a killed process)
    zstd_level: int = 1
    scene_period: float = 0.5  # one /viz/scene update per this many simulated seconds
    path_points: int = 500  # at most this many points per path in the scene
    progress: float = 10.0  # seconds between progress lines of a run and of a sweep (0: none)


@dataclass
class Config:
    defaults: List[Any] = field(
        default_factory=lambda: [
            "_self_",
            {"plant": "paper"},
            {"disturbance": "paper"},
            {"trajectory": "circle"},
            {"controller": "actor_critic"},
            {"sim": "continuous"},
            {"logging": "default"},
        ]
    )
    plant: PlantConf = MISSING
    disturbance: DisturbanceConf = MISSING
    trajectory: TrajectoryConf = MISSING
    controller: Any = MISSING
    sim: SimConf = MISSING
    logging: LoggingConf = MISSING
    seed: int = 0
    # Skip the run when its run directory is already complete for this config (sweep.py).
    resume: bool = False
    # Free scalars for sweeps: presets interpolate them into list-valued fields, e.g.
    # controller.xi: [${vars.xi}, ${vars.xi}], so a grid or an Optuna sampler sets one number
    # and the sweep table gets one numeric column.
    vars: Dict[str, Any] = field(default_factory=dict)


#: The schemas an option builds on (``defaults: [/schema/NAME@_here_]`` in conf/GROUP/*.yaml),
#: in a group of their own, as Hydra's "schema in a different config group" pattern has them:
#: so a group's options are its conf files only, and ``controller=glob(*)`` sweeps controllers.
SCHEMA_GROUP = "schema"
SCHEMAS = {"plant": PlantConf, "disturbance": DisturbanceConf, "trajectory": TrajectoryConf,
           "actor_critic": ActorCriticConf, "pd": PDConf, "lqr": LQRConf, "mlp_actor_critic": MLPConf,
           "sim": SimConf, "logging": LoggingConf}


def register() -> None:
    cs = ConfigStore.instance()
    cs.store(name="base_config", node=Config)
    for name, node in SCHEMAS.items():
        cs.store(group=SCHEMA_GROUP, name=name, node=node)


register()
