"""TGCP's configs: the agent's (``agent.*``), the network's sizes (``agent.net.*``) and the
loss weights (``agent.loss.*``). Torch-free, so that listing plugins imports no torch."""

from __future__ import annotations

from dataclasses import dataclass, field

from tocd_bench.contract import PluginConfig

from .._control import SpeedGains


@dataclass
class TgcpNetConfig:
    """Sizes of the TGCP network; every layer size is derived from these fields.

    Parameters
    ----------
    image_height, image_width : int
        Camera frame size [px]; the network accepts only this size.
    channels : tuple[int, ...]
        Output channels of each 3x3 conv stage (conv + BatchNorm + ReLU).
    strides : tuple[int, ...]
        Stride of each conv stage, same length as ``channels``.
    min_feature_size : int
        Smallest allowed side of the final feature map [cells]; attention needs a grid.
    spatial_channels : int
        Channels of the 1x1 reduction whose flattened map feeds the trajectory branch
        (a mean over the map would dilute a traffic light, one cell, 1 / (h w)).
    measurement_dim : int
        Width of the measurement embedding (speed, command one-hot, target point).
    feature_dim : int
        Width of the joint trajectory/control features and of both GRU hidden states.
    head_dim : int
        Hidden width of the small MLP heads (speed, value, policy, attention).
    n_waypoints : int
        Future waypoints decoded by the trajectory branch (ego frame, one per GRU step).
    n_future_ctrl : int
        Future control steps after the current one; needs ``<= n_waypoints`` because
        step k attends with the k-th trajectory hidden state.
    speed_scale : float
        Speed normalisation [m/s] for the measurement encoder.
    target_scale : float
        Position normalisation [m] for the target point and waypoint inputs.
    affordances : tuple[str, ...]
        Scene facts an auxiliary head learns in training (names of the dataset's
        ``affordances``, e.g. the distance to the next stop line and whether the expert
        stops there); empty: no head. Like TCP's speed head, it makes the features carry
        what the actions depend on; nothing reads it when the agent drives, so an installed
        checkpoint leaves it out.
    affordance_source : str
        What the head reads: ``features``, the joint features of both branches, or ``map``,
        the encoder's feature map through its own 1x1 reduction (the light does not pass
        the joint features from afar; the map still holds it).
    """

    image_height: int = 96
    image_width: int = 256
    channels: tuple[int, ...] = (32, 48, 64, 96, 128)
    strides: tuple[int, ...] = (2, 2, 2, 2, 1)
    min_feature_size: int = 2
    spatial_channels: int = 16
    measurement_dim: int = 64
    feature_dim: int = 128
    head_dim: int = 64
    n_waypoints: int = 4
    n_future_ctrl: int = 4
    speed_scale: float = 10.0  # [m/s]
    target_scale: float = 20.0  # [m]
    affordances: tuple[str, ...] = ()
    affordance_source: str = "features"

    def feature_size(self) -> tuple[int, int]:
        """Height and width of the encoder's final feature map [cells] (3x3, padding 1)."""
        h, w = self.image_height, self.image_width
        for s in self.strides:
            h, w = (h - 1) // s + 1, (w - 1) // s + 1
        return h, w

    def validate(self) -> None:
        """Raise a one-line ``ValueError`` for an inconsistent config."""
        if len(self.channels) != len(self.strides) or not self.channels:
            raise ValueError(f"channels {self.channels} and strides {self.strides} must be "
                             "non-empty and of equal length")
        h, w = self.feature_size()
        if min(h, w) < self.min_feature_size:
            raise ValueError(f"image {self.image_height}x{self.image_width} is too small for the "
                             f"encoder: feature map {h}x{w} < {self.min_feature_size} cells")
        if self.affordance_source not in ("features", "map"):
            raise ValueError(f"affordance_source must be features or map, got "
                             f"{self.affordance_source!r}")
        if len(set(self.affordances)) != len(self.affordances):
            raise ValueError(f"affordances {list(self.affordances)} names one twice")
        if not 1 <= self.n_future_ctrl <= self.n_waypoints:
            raise ValueError(f"need 1 <= n_future_ctrl ({self.n_future_ctrl}) <= n_waypoints "
                             f"({self.n_waypoints})")


@dataclass
class TgcpLossWeights:
    """Weights of the TCP loss terms (paper defaults) and the Beta target clamp.

    ``total = traj * (L_wp + feat * L_feat_traj)
    + ctrl * (L_ctrl + ctrl_future * L_ctrl_future + feat * L_feat_ctrl)
    + aux * (value * L_value + speed * L_speed + affordance * L_affordance)``.
    """

    traj: float = 1.0
    ctrl: float = 1.0
    ctrl_future: float = 1.0
    aux: float = 1.0
    feat: float = 0.05
    value: float = 0.001
    speed: float = 0.05
    affordance: float = 1.0  # not in TCP: the auxiliary scene-fact head (net.affordances)
    beta_eps: float = 0.01  # expert actions mapped to [0, 1] are clamped to (eps, 1 - eps)


@dataclass
class TgcpConfig(PluginConfig):
    """TGCP agent: checkpoint, TCP's branch fusion and controller; ``net``, ``loss`` and the
    label settings for training."""

    checkpoint: str | None = None  # null: the shipped checkpoints/tgcp.pt
    # [0.5, 1] weight of the branch TCP trusts in the situation: the control branch when
    # turning, the trajectory branch otherwise (TCP's own agent: 0.7). 0.5 drove best for
    # the shipped checkpoint on held-out training-town routes
    lambda_c: float = 0.5
    turning_steer: float = 0.1  # |trajectory steer| above this counts as turning
    action_estimate: str = "mean"  # point estimate of the Beta head: mean | mode
    # waypoint controller: PI on the speed the waypoints imply, pure pursuit (TCP's brake rules)
    brake_speed: float = 0.4  # [m/s] waypoint speed below which it brakes
    brake_ratio: float = 1.1  # brake when speed > brake_ratio * waypoint speed
    speed: SpeedGains = field(default_factory=SpeedGains)
    max_throttle: float = 0.75
    threads: int | None = 1  # torch intra-op threads at run time; null: torch's default
    # run a traced, frozen network optimised for inference (the same outputs to float
    # rounding, faster per slot); false: the eager network
    optimize: bool = True
    # training: label sampling, label spacing, network sizes, loss weights (run time uses
    # the checkpoint's)
    standstill_keep: float = 0.05  # share of "standing and staying" slots trained on
    waypoint_stride: int = 10  # [slots] between waypoints (TCP: 0.5 s)
    ctrl_stride: int = 5  # [slots] between future control steps
    net: TgcpNetConfig = field(default_factory=TgcpNetConfig)
    loss: TgcpLossWeights = field(default_factory=TgcpLossWeights)
    # scale of each scene fact net.affordances may name (the expert's): the head predicts
    # min(value, scale) / scale, so each squared error is of order one (light_stop is 0 or 1)
    affordance_scales: dict[str, float] = field(default_factory=lambda: {
        "light_distance": 50.0, "light_stop": 1.0, "lead_gap": 50.0, "lead_speed": 10.0,
        "ped_gap": 50.0, "yield_gap": 50.0, "ped_road": 50.0})

    def dataset_needs(self) -> dict[str, int]:
        return {"future_slots": self.net.n_future_ctrl * self.ctrl_stride}
