"""The plugin contract: one abstract base per kind and the payloads they exchange.

The closed loop (:mod:`tocd_bench.loop.closed_loop`) owns the wiring. A codec never calls a
channel and an agent never touches the world; each plugin receives and returns
the named payloads defined here.

Units: time in slots of ``tau`` seconds, distances in metres, speeds in m/s,
angles in radians, SNR in dB, channel symbols complex with unit average power.
"""

from __future__ import annotations

import abc
import hashlib
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar, Literal, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:
    from tocd_bench.contract.training import LatentTraining, Trainable


def source_version(path: str | None) -> str:
    """``src-`` + 12 hex digits of the SHA-256 of the file at ``path`` (empty: no file)."""
    if not path:
        return ""
    try:
        return "src-" + hashlib.sha256(Path(path).read_bytes()).hexdigest()[:12]
    except OSError:
        return ""


@dataclass
class PluginConfig:
    """Base of every plugin's dataclass config.

    ``name`` is filled in by the registry with the registered name, so that
    a resolved config says which plugin it configures.
    """

    name: str = ""

    def dataset_needs(self) -> dict[str, int]:
        """The least of each dataset length a plugin with this config trains on, by the
        collect setting that sets it (tgcp: ``{"future_slots": 20}``); ``tocd-bench collect``
        refuses a dataset too short for every learner. Empty: it needs nothing."""
        return {}


class Plugin(abc.ABC):  # noqa: B024 - a common base, the kinds add the abstract hooks
    """Common base: a plugin is built once per job from its config and re-seeded per episode.

    The loop calls :meth:`seed` at every episode start with a generator derived from
    (base seed, town, route, weather, repetition); plugins draw all randomness from
    ``self.rng``, never from a module-level RNG.
    """

    def __init__(self, cfg: PluginConfig) -> None:
        self.cfg = cfg
        self.rng = np.random.default_rng(0)

    def seed(self, rng: np.random.Generator) -> None:
        self.rng = rng

    def version(self) -> str:
        """A string that changes whenever results would (recorded, and part of what a
        resumed job must match); default: the module's ``__version__``, else ``src-`` and
        the first 12 hex digits of the SHA-256 of the module's source file, so that an
        edited plugin never resumes with episodes of its old code."""
        module = sys.modules[type(self).__module__]
        if hasattr(module, "__version__"):
            return str(module.__version__)
        return source_version(getattr(module, "__file__", None))

    @property
    def label(self) -> str:
        """How records and tables name this plugin; one with several backends says which ran."""
        return self.cfg.name

    def trainable(self, peers: dict[str, Plugin]) -> Trainable | None:
        """What ``tocd-bench train`` fits for this plugin, or ``None`` (nothing to train).

        ``peers`` are the job's plugins by kind (a codec trained over the channel reads
        ``peers["channel"]``). See :class:`tocd_bench.contract.Trainable`.
        """
        return None


# --------------------------------------------------------------------------- world


@dataclass
class Action:
    """A CARLA-style vehicle control.

    Parameters
    ----------
    steer : float
        In [-1, 1]; positive turns right (clockwise seen from above).
    throttle : float
        In [0, 1].
    brake : float
        In [0, 1].
    """

    steer: float = 0.0
    throttle: float = 0.0
    brake: float = 0.0

    def clipped(self) -> Action:
        """The control limited to its ranges (plain floats: this runs every slot)."""
        return Action(
            min(max(float(self.steer), -1.0), 1.0),
            min(max(float(self.throttle), 0.0), 1.0),
            min(max(float(self.brake), 0.0), 1.0),
        )


@dataclass
class Measurements:
    """The state information m_t that travels with each frame (lossless).

    Parameters
    ----------
    speed : float
        Ego speed [m/s].
    command : int
        High-level navigation command, CARLA ``RoadOption`` numbering:
        1 LEFT, 2 RIGHT, 3 STRAIGHT, 4 LANEFOLLOW.
    target_point : numpy.ndarray
        ``[2]`` float32, next route node in the ego frame [m]: x forward, y right.
    timestamp : int
        Capture slot index t.
    """

    speed: float
    command: int
    target_point: np.ndarray
    timestamp: int


@dataclass
class Observation:
    """What the world shows at one slot.

    Parameters
    ----------
    image : numpy.ndarray
        ``[H, W, 3]`` uint8 RGB camera frame.
    measurements : Measurements
        State information m_t.
    privileged : Any
        World-specific full state (actors, lights, route); only agents that
        declare ``"privileged"`` in ``consumes`` may read it.
    """

    image: np.ndarray
    measurements: Measurements
    privileged: Any = None


@dataclass
class Event:
    """A scored occurrence reported by the world, e.g. a collision.

    Parameters
    ----------
    kind : str
        One of ``collision_pedestrian``, ``collision_vehicle``,
        ``collision_static``, ``red_light``, ``stop_sign``.
    slot : int
        Slot index at which it happened.
    position : tuple[float, float]
        Ego position [m] in world coordinates.
    other_id : int
        Identifier of the other actor (or light), -1 if none.
    """

    kind: str
    slot: int
    position: tuple[float, float]
    other_id: int = -1


@dataclass
class StepInfo:
    """Per-slot facts the scorer needs, in world coordinates.

    Parameters
    ----------
    position : tuple[float, float]
        Ego position [m].
    speed : float
        Ego speed [m/s].
    in_route_lanes : bool
        Whether the ego is inside a lane of its route (CARLA's
        ``OutsideRouteLanesTest``: sidewalks, the opposite lane and lanes
        of other roads are outside).
    events : list[Event]
        What happened during this slot.
    """

    position: tuple[float, float]
    speed: float
    in_route_lanes: bool
    events: list[Event] = field(default_factory=list)


@dataclass
class Route:
    """A route to drive: a dense polyline with the nominal navigation commands.

    Parameters
    ----------
    points : numpy.ndarray
        ``[N, 2]`` float64 route points [m], spaced about 1 m apart.
    commands : numpy.ndarray
        ``[N]`` int8 navigation command at each point (see :class:`Measurements`).
    stop_lines : numpy.ndarray
        ``[L]`` float64 arc lengths [m] of the traffic-light stop lines the route passes,
        in order (empty for a world without lights).
    """

    points: np.ndarray
    commands: np.ndarray
    stop_lines: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def length(self) -> float:
        """Route length [m]."""
        return float(np.linalg.norm(np.diff(self.points, axis=0), axis=1).sum())


@dataclass(frozen=True)
class VehicleSpec:
    """The ego vehicle as its world simulates it: what an agent's controller steers.

    Parameters
    ----------
    wheelbase : float
        Front to rear axle [m].
    rear_axle : float
        Vehicle centre back to the rear axle [m].
    max_steer : float
        Front wheel angle at ``|steer| = 1`` [rad].
    length, width : float
        Body size [m].
    """

    wheelbase: float
    rear_axle: float
    max_steer: float
    length: float
    width: float


class World(Plugin):
    """A driving world with a gymnasium-style interface; one ``step`` is one slot.

    ``reset(seed, options)`` takes ``options = {"town": str, "route": int,
    "weather": str}`` and must raise ``ValueError`` naming the valid choices for
    an unknown town, route or weather. ``validate(options)`` does that check
    alone, so a run can refuse bad input before any episode.

    A world with ``spans = True`` also takes ``options["span"] = (start, end)`` [m]: drive
    only that part of the route (a *section*), as a route of its own: the ego starts
    standing at ``start``, the goal is at ``end``, the rest of the world runs as usual.
    """

    tau: float = 0.05  # [s] slot duration, one world step
    vehicle: VehicleSpec | None = None  # the ego; None: a world without one to steer
    spans: bool = False  # reset takes options["span"]: sections of the fixed routes

    @abc.abstractmethod
    def towns(self, split: Literal["train", "test"]) -> list[str]:
        """Town names of a split."""

    @abc.abstractmethod
    def weathers(self) -> list[str]:
        """Weather names."""

    @abc.abstractmethod
    def routes(self, town: str) -> list[int]:
        """Identifiers of the fixed evaluation routes of ``town``."""

    def route(self, town: str, route: int) -> Route:
        """The fixed route ``route`` of ``town``, as an episode on it would drive it."""
        raise NotImplementedError(f"world {self.cfg.name!r} does not show its routes")

    def validate(self, options: dict[str, Any]) -> None:
        """Raise ``ValueError`` if ``options`` names an unknown town, route or weather, or a
        span the route does not have.

        ``options["route"] = None`` checks the town and weather only.
        """
        towns = self.towns("train") + self.towns("test")
        if options["town"] not in towns:
            raise ValueError(f"unknown town {options['town']!r}; choose from {towns}")
        if options["weather"] not in self.weathers():
            raise ValueError(
                f"unknown weather {options['weather']!r}; choose from {self.weathers()}"
            )
        if options["route"] is not None and options["route"] not in self.routes(options["town"]):
            raise ValueError(
                f"unknown route {options['route']!r} in {options['town']}; "
                f"choose from {self.routes(options['town'])}"
            )
        span = options.get("span")
        if span is not None:
            if not self.spans:
                raise ValueError(f"world {self.cfg.name!r} drives whole routes only, not the "
                                 f"section {list(span)}")
            length = self.route(options["town"], options["route"]).length
            if not (len(span) == 2 and 0.0 <= span[0] < span[1] <= length + 1e-6):
                raise ValueError(f"section {list(span)} of route {options['route']} in "
                                 f"{options['town']} must be [start, end] m with "
                                 f"0 <= start < end <= {length:.1f}")

    @abc.abstractmethod
    def reset(
        self, seed: int, options: dict[str, Any]
    ) -> tuple[Observation, dict[str, Any]]:
        """Start an episode. ``info`` holds ``"route": Route`` and ``"step": StepInfo``."""

    @abc.abstractmethod
    def step(
        self, action: Action
    ) -> tuple[Observation, float, bool, bool, dict[str, Any]]:
        """Advance one slot; ``info["step"]`` is a :class:`StepInfo`."""

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release resources."""


# --------------------------------------------------------------------------- codec


@dataclass
class Payload:
    """What the vehicle transmits for one frame.

    Exactly one of ``data`` (digital codecs) or ``symbols`` (analog JSCC) is set.

    Parameters
    ----------
    data : bytes | None
        Compressed bit stream.
    symbols : numpy.ndarray | None
        ``[l_z]`` complex64 channel symbols, average power <= 1.
    meta : dict
        Codec side information assumed to arrive losslessly (e.g. image shape). Its
        ``side_bits`` (int), where a codec sets it, is how many bits that side information
        would take (JSCC-VIB's symbol indices): records report it per frame, the channel
        does not carry it.
    """

    data: bytes | None = None
    symbols: np.ndarray | None = None
    meta: dict[str, Any] = field(default_factory=dict)


@dataclass
class Decoded:
    """What the edge obtains from a payload.

    Parameters
    ----------
    image : numpy.ndarray | None
        ``[H, W, 3]`` uint8, when the codec delivers images.
    latent : numpy.ndarray | None
        Codec-specific features, when it delivers latents.
    ok : bool
        False when decoding failed (the loop's failure policy applies).
    damaged : bool
        True when the decoder made its output from a stream it found damaged (it warned,
        e.g. libjpeg's "Corrupt JPEG data"): the frame is used, and counted.
    """

    image: np.ndarray | None = None
    latent: np.ndarray | None = None
    ok: bool = True
    damaged: bool = False


class Codec(Plugin):
    """Source (or joint source-channel) coder on the vehicle and its decoder at the edge.

    ``payload`` says what ``encode`` emits: ``"bytes"`` go through the digital
    link (FEC + modulation); ``"symbols"`` go to the channel directly.
    ``delivers`` says what the edge receives: ``"image"`` or ``"latent"``.
    """

    payload: ClassVar[Literal["bytes", "symbols"]] = "bytes"
    delivers: ClassVar[Literal["image", "latent"]] = "image"
    symbols_for: Callable[[int], int] | None = None

    def bind_link(self, symbols_for: Callable[[int], int]) -> None:
        """Told by the loop, for byte codecs: channel uses [complex symbols] for n bytes.

        Rate control (``target_ratio`` = l_z / l_x) needs it to turn a symbol budget
        into a byte budget under the link's code and modulation.
        """
        self.symbols_for = symbols_for

    @abc.abstractmethod
    def encode(self, image: np.ndarray) -> Payload:
        """Encode one ``[H, W, 3]`` uint8 frame."""

    @abc.abstractmethod
    def decode(self, payload: Payload, csi: ChannelOutput | None) -> Decoded:
        """Decode what arrived; must not raise on a corrupted stream."""

    def latent_training(self, peers: dict[str, Plugin]) -> LatentTraining | None:
        """This codec's part when the agent that reads its latent trains it too (``tocd-bench
        train agent=A codec=C``), or ``None``: it does not train that way. ``peers`` as for
        :meth:`trainable`. See :class:`tocd_bench.contract.LatentTraining`."""
        return None


# --------------------------------------------------------------------------- channel


@dataclass
class ChannelOutput:
    """Received, equalised symbols with the receiver's channel knowledge.

    Parameters
    ----------
    symbols : numpy.ndarray
        ``[n]`` complex64 equalised symbols.
    csi : numpy.ndarray
        ``[n]`` complex64 channel coefficient h of each symbol.
    noise_var : numpy.ndarray
        ``[n]`` float32 effective noise variance per symbol after equalisation.
    """

    symbols: np.ndarray
    csi: np.ndarray
    noise_var: np.ndarray


class Channel(Plugin):
    """A wireless channel, modulation-agnostic: complex symbols in, equalised symbols out.

    ``noiseless`` is True for a channel that never alters a symbol (h = 1, no noise):
    the digital link then knows every block arrives and skips simulating the frame.
    """

    noiseless: ClassVar[bool] = False

    @abc.abstractmethod
    def transmit(self, symbols: np.ndarray) -> ChannelOutput:
        """Send ``[n]`` complex64 symbols of unit average power."""

    def at_snr(self, snr_db: float) -> Channel | None:
        """The same channel at ``snr_db`` [dB] (Es/N0), for training over an SNR range;
        ``None`` for a channel without an SNR to set (the default)."""
        return None


# --------------------------------------------------------------------------- agent


@dataclass
class Delay:
    """The end-to-end delay split, in slots (delta = e + u + a + d + c)."""

    encode: int = 0
    uplink: int = 0
    agent: int = 0
    downlink: int = 0
    control: int = 0

    @property
    def total(self) -> int:
        return self.encode + self.uplink + self.agent + self.downlink + self.control

    @property
    def eu(self) -> int:
        return self.encode + self.uplink


@dataclass
class EdgeObservation:
    """What the agent on the edge server sees at slot ``now``.

    Parameters
    ----------
    now : int
        Current slot at the edge.
    measurements : Measurements
        m of the frame in use; ``measurements.timestamp`` is its capture slot.
    delay : Delay
        Delay split; the command decided now is executed at
        ``now + delay.agent + delay.downlink + delay.control``.
    image : numpy.ndarray | None
        ``[H, W, 3]`` uint8 decoded frame, if the codec delivers images.
    latent : numpy.ndarray | None
        Decoded latent, if the codec delivers latents.
    csi : ChannelOutput | None
        The channel knowledge of the frame in use (``None`` for an ideal link).
    privileged : Any
        World state at the frame's capture slot (for ``"privileged"`` agents).
    stale : int
        Slots by which the frame in use is older than the newest one sent.
    """

    now: int
    measurements: Measurements
    delay: Delay
    image: np.ndarray | None = None
    latent: np.ndarray | None = None
    csi: ChannelOutput | None = None
    privileged: Any = None
    stale: int = 0


class Agent(Plugin):
    """A driving policy on the edge server.

    ``consumes`` lists what it reads from :class:`EdgeObservation`; the loop
    refuses, before any episode, a codec that cannot deliver it.
    """

    consumes: ClassVar[frozenset[str]] = frozenset({"image"})

    def __init__(self, cfg: PluginConfig) -> None:
        super().__init__(cfg)
        self.vehicle: VehicleSpec | None = None
        self.tau = World.tau

    def bind_world(self, world: World) -> None:
        """Called once before the first episode: the ego this agent steers
        (``world.vehicle``) and the slot length ``world.tau`` [s]."""
        self.vehicle, self.tau = world.vehicle, world.tau

    def require_vehicle(self) -> VehicleSpec:
        """The bound ego, or a one-line error for a world that publishes none."""
        if self.vehicle is None:
            raise ValueError(f"agent {self.cfg.name!r} steers the world's ego, and the world "
                             "publishes no VehicleSpec (World.vehicle)")
        return self.vehicle

    @property
    def reads_privileged(self) -> bool:
        """Whether ``consumes`` declares the privileged world state: the loop and collect
        hand it to no other agent (``EdgeObservation.privileged`` stays ``None``)."""
        return "privileged" in self.consumes

    def reset(self, route: Route) -> None:  # noqa: B027 - optional hook
        """Called at the start of each episode."""

    @abc.abstractmethod
    def act(self, obs: EdgeObservation) -> Action:
        """The command to execute ``obs.delay.agent + downlink + control`` slots from now."""


class LabelPlan(Protocol):
    """What a labeller decided at one slot, as ``tocd-bench collect`` records it.

    ``action``: the control it returned; ``waypoints`` ``[plan_slots, 2]`` float32
    positions it expects at slots ``t + 1 .. t + plan_slots`` in the ego frame of slot t
    (x forward, y right [m]); ``speeds`` ``[plan_slots]`` float32 planned speeds [m/s];
    ``target_speed`` the speed it tracks now [m/s]; ``affordances`` ``[len(affordances)]``
    float32 scene facts named by the labeller's ``affordances``.
    """

    action: Action
    waypoints: np.ndarray
    speeds: np.ndarray
    target_speed: float
    affordances: np.ndarray


@runtime_checkable
class Labeller(Protocol):
    """An agent that labels collected data (``agent=`` of ``tocd-bench collect``): after
    each :meth:`Agent.act`, ``last_plan`` describes that slot's decision, and
    ``affordances`` names the scene facts in every plan (may be empty)."""

    affordances: tuple[str, ...]

    @property
    def last_plan(self) -> LabelPlan | None: ...
