"""The TGCP network (TCP, Wu et al. 2022) sized for a CPU, its losses and its Beta action head.

Tensors in, tensors out: no controller state, no device placement, no I/O. The agent plugin owns
the PID controller on the waypoints, the branch fusion (lambda_c) and moving frames to tensors.

Action convention of the control branch: two Beta-distributed actions per step, index 0 the
steer and index 1 the acceleration, both sampled in [0, 1] and mapped affinely to [-1, 1]
(acceleration > 0 is throttle, < 0 is brake, as TCP).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import torch
import torch.nn.functional as F
from torch import nn

N_COMMANDS = 4  # CARLA RoadOption 1 LEFT, 2 RIGHT, 3 STRAIGHT, 4 LANEFOLLOW
N_ACTIONS = 2  # steer, acceleration


@dataclass
class TgcpNetConfig:
    """Sizes of the TGCP network; every layer size is derived from these fields.

    Parameters
    ----------
    image_height, image_width : int
        Camera frame size [px]; the network accepts only this size.
    frames : int
        Frames stacked on the channel axis: the current one and ``frames - 1`` earlier
        ones. A single frame cannot tell a lead car that stands from one that drives off;
        two frames show the gap change.
    frame_stride : int
        Slots between stacked frames (10: 0.5 s).
    channels : tuple[int, ...]
        Output channels of each conv stage (conv + BatchNorm + ReLU).
    strides : tuple[int, ...]
        Stride of each conv stage, same length as ``channels``.
    kernels : tuple[int, ...]
        Kernel side of each conv stage; empty: 3 everywhere. An odd kernel is padded to keep
        ``ceil(n / stride)`` cells; an even one must equal its stride: a patchify stage
        (ConvNeXt's stem) that maps each ``k x k`` patch to a cell without overlap. A 4x4
        patchify stem with 48 channels, as many as a patch's pixels, replaces the default's
        first two stages and their 48 x 128 map, about half of the training step on a
        CPU: it trains 1.75-1.82 times faster and, in one recipe run, drove far worse
        (docs/learning, "A 4x4 patchify stem").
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
        Future control steps after the current one (l_p); needs ``<= n_waypoints`` because
        step k attends with the k-th trajectory hidden state.
    speed_scale : float
        Speed normalisation [m/s] for the measurement encoder.
    target_scale : float
        Position normalisation [m] for the target point and waypoint inputs.
    affordances : tuple[str, ...]
        Scene facts an auxiliary head predicts (names of the dataset's ``affordances``,
        e.g. the distance to the next stop line and whether the expert stops there); empty:
        no head. Trained with the rest, it makes the features carry what the actions depend
        on, as TCP's speed head does; the agent's guard may brake on its output.
    affordance_source : str
        What the head reads: ``features``, the joint features of both branches, or ``map``,
        the encoder's feature map through its own 1x1 reduction (as the trajectory branch
        reads it). The joint features are a bottleneck the light does not pass from afar
        (docs/learning); the map still holds it.
    affordance_heads : tuple[int, ...]
        How many facts each of separate heads predicts, in the order of ``affordances``
        (the sizes sum to their number); empty: one head for all. Heads share nothing
        but their input, so one can be trained, or replaced (:func:`join_fact_heads`),
        without changing what another predicts.
    affordance_inputs : bool
        Feed the head's predictions (detached: the head learns only from its own loss) to
        both decoders at every step, beside their inputs, so that the waypoints and actions
        are decided on the facts the network names, as conditional affordance learning
        (Sauer et al. 2018) drives on its affordances. Needs ``affordances``.
    """

    image_height: int = 96
    image_width: int = 256
    frames: int = 1
    frame_stride: int = 10  # [slots]
    channels: tuple[int, ...] = (32, 48, 64, 96, 128)
    strides: tuple[int, ...] = (2, 2, 2, 2, 1)
    kernels: tuple[int, ...] = ()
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
    affordance_heads: tuple[int, ...] = ()
    affordance_inputs: bool = False
    affordance_source: str = "features"

    def feature_size(self) -> tuple[int, int]:
        """Height and width of the encoder's final feature map [cells]."""
        h, w = self.image_height, self.image_width
        for k, s in zip(self.stage_kernels(), self.strides, strict=True):
            if k % 2:  # padding (k - 1) / 2: out = floor((n - 1) / s) + 1
                h, w = (h - 1) // s + 1, (w - 1) // s + 1
            else:  # patchify, k == s, no padding: out = floor(n / s)
                h, w = h // s, w // s
        return h, w

    def stage_kernels(self) -> tuple[int, ...]:
        """Kernel side of each conv stage (``kernels``, or 3 for every stage)."""
        return tuple(self.kernels) or (3,) * len(self.strides)

    def validate(self) -> None:
        """Raise a one-line ``ValueError`` for an inconsistent config."""
        if len(self.channels) != len(self.strides) or not self.channels:
            raise ValueError(f"channels {self.channels} and strides {self.strides} must be "
                             "non-empty and of equal length")
        kernels = self.stage_kernels()
        if len(kernels) != len(self.strides) or any(
                k < 1 or (k % 2 == 0 and k != s)
                for k, s in zip(kernels, self.strides, strict=False)):  # lengths: just above
            raise ValueError(f"kernels {tuple(self.kernels)} must give each of the "
                             f"{len(self.strides)} stages an odd side, or an even one equal to "
                             f"its stride (strides {tuple(self.strides)})")
        h, w = self.feature_size()
        if min(h, w) < self.min_feature_size:
            raise ValueError(f"image {self.image_height}x{self.image_width} is too small for the "
                             f"encoder: feature map {h}x{w} < {self.min_feature_size} cells")
        if self.affordance_source not in ("features", "map"):
            raise ValueError(f"affordance_source must be features or map, got "
                             f"{self.affordance_source!r}")
        if self.affordance_heads and (min(self.affordance_heads) < 1
                                      or sum(self.affordance_heads) != len(self.affordances)):
            raise ValueError(f"affordance_heads {tuple(self.affordance_heads)} must be sizes "
                             f">= 1 that sum to the {len(self.affordances)} affordances")
        if self.affordance_inputs and not self.affordances:
            raise ValueError("affordance_inputs needs a head: name the facts in affordances")
        if self.frames < 1 or self.frame_stride < 1:
            raise ValueError(f"frames ({self.frames}) and frame_stride ({self.frame_stride}) "
                             "must be >= 1")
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


def _mlp(n_in: int, n_hidden: int, n_out: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(n_in, n_hidden), nn.ReLU(inplace=True),
                         nn.Linear(n_hidden, n_out))


class ImageEncoder(nn.Module):
    """Strided conv stack: frame -> feature map and its spatial mean.

    Input
    -----
    image : [B, 3 frames, H, W], float32 in [0, 1]

    Output
    ------
    fmap : [B, C, h, w], float32 with ``C = channels[-1]`` and ``(h, w) = cfg.feature_size()``
    pooled : [B, C], float32
    """

    def __init__(self, cfg: TgcpNetConfig):
        super().__init__()
        layers: list[nn.Module] = []
        c_in = 3 * cfg.frames
        for c_out, s, k in zip(cfg.channels, cfg.strides, cfg.stage_kernels(), strict=True):
            layers += [nn.Conv2d(c_in, c_out, k, stride=s, padding=k // 2 if k % 2 else 0,
                                 bias=False),
                       nn.BatchNorm2d(c_out), nn.ReLU(inplace=True)]
            c_in = c_out
        self.net = nn.Sequential(*layers)

    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        fmap = self.net(image)
        return fmap, fmap.mean(dim=(2, 3))


class SpatialAttention(nn.Module):
    """Softmax weights over the feature-map cells from a query vector, and the attended feature.

    Input
    -----
    query : [B, n_query], float32
    fmap : [B, C, h, w], float32

    Output
    ------
    attended : [B, C], float32 (attention-weighted sum over the h*w cells)
    """

    def __init__(self, n_query: int, n_hidden: int, n_cells: int):
        super().__init__()
        self.logits = _mlp(n_query, n_hidden, n_cells)

    def forward(self, query: torch.Tensor, fmap: torch.Tensor) -> torch.Tensor:
        weights = torch.softmax(self.logits(query), dim=1)  # [B, h*w]
        return torch.einsum("bcn,bn->bc", fmap.flatten(2), weights)


class FactHeads(nn.Module):
    """Separate scene-fact heads on one input, their outputs side by side.

    Input: what each head reads (the encoder map or the joint features). Output:
    [B, sum of the heads' facts], float32, the first head's facts first.
    """

    def __init__(self, heads: list[nn.Module]):
        super().__init__()
        self.heads = nn.ModuleList(heads)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.cat([head(x) for head in self.heads], 1)


class TgcpNet(nn.Module):
    """TCP's two-branch network: GRU waypoint decoder and trajectory-guided control GRU.

    Parameters
    ----------
    cfg : TgcpNetConfig
        Sizes; validated here (``ValueError`` when inconsistent).

    Input
    -----
    image : [B, 3 frames, H, W], uint8 in [0, 255] or float in [0, 1]
        Camera frames (RGB), H, W as in the config: the current frame's three channels,
        then each earlier frame's, newest first.
    speed : [B], float
        Ego speed [m/s].
    command : [B], int64
        Navigation command, CARLA RoadOption 1..4.
    target_point : [B, 2], float
        Next route node in the ego frame [m] (x forward, y right).

    Output
    ------
    dict of float32 tensors:
        ``waypoints`` [B, n_waypoints, 2]: future ego positions [m], ego frame;
        ``alpha``, ``beta`` [B, 1 + n_future_ctrl, 2]: Beta parameters (> 1) of (steer,
        acceleration) in [0, 1], step 0 is the current slot, step k the k-th future slot;
        ``speed`` [B]: predicted current speed [m/s];
        ``value_traj``, ``value_ctrl`` [B]: value predictions of the two branches;
        ``traj_feature`` [B, feature_dim]: trajectory feature r^traj;
        ``ctrl_features`` [B, 1 + n_future_ctrl, feature_dim]: control features r^ctrl;
        ``traj_hidden`` [B, n_waypoints, feature_dim]: trajectory GRU states;
        ``affordances`` [B, len(affordances)]: the scene facts, in the units the head was
        trained in (only with ``cfg.affordances``).
    """

    def __init__(self, cfg: TgcpNetConfig):
        super().__init__()
        cfg.validate()
        self.cfg = cfg
        c = cfg.channels[-1]
        h, w = cfg.feature_size()
        d, m, k = cfg.feature_dim, cfg.measurement_dim, cfg.head_dim
        n_beta = 2 * N_ACTIONS
        n_facts = len(cfg.affordances) if cfg.affordance_inputs else 0

        self.encoder = ImageEncoder(cfg)
        self.measurements = _mlp(1 + N_COMMANDS + 2, m, m)
        self.speed_head = _mlp(c, k, 1)

        self.spatial = nn.Sequential(
            nn.Conv2d(c, cfg.spatial_channels, 1), nn.ReLU(inplace=True), nn.Flatten(),
            nn.Linear(cfg.spatial_channels * h * w, c), nn.ReLU(inplace=True))
        self.join_traj = nn.Sequential(_mlp(c + m, d, d), nn.ReLU(inplace=True))
        self.value_traj = _mlp(d, k, 1)
        # input: current waypoint and target point, both scaled by target_scale (+ the facts)
        self.decoder_traj = nn.GRUCell(2 + 2 + n_facts, d)
        self.output_traj = _mlp(d, k, 2)

        self.init_att = SpatialAttention(m, k, h * w)
        self.join_ctrl = nn.Sequential(_mlp(c + m, d, d), nn.ReLU(inplace=True))
        self.value_ctrl = _mlp(d, k, 1)
        self.policy_head = _mlp(d, k, n_beta)
        # input: previous control feature and its Beta parameters (TCP feeds mu and sigma)
        # (+ the facts)
        self.decoder_ctrl = nn.GRUCell(d + n_beta + n_facts, d)
        self.wp_att = SpatialAttention(2 * d, k, h * w)
        self.merge = _mlp(d + c, d, d)
        self.output_ctrl = _mlp(d, d, d)
        n_aff = len(cfg.affordances)
        if not n_aff:
            self.affordance_head = None
        elif cfg.affordance_heads:
            self.affordance_head = FactHeads([self._fact_head(n) for n in cfg.affordance_heads])
        else:
            self.affordance_head = self._fact_head(n_aff)
        self._frozen = False

    def _fact_head(self, n_facts: int) -> nn.Sequential:
        cfg = self.cfg
        if cfg.affordance_source == "features":
            return _mlp(2 * cfg.feature_dim, cfg.head_dim, n_facts)
        h, w = cfg.feature_size()
        return nn.Sequential(
            nn.Conv2d(cfg.channels[-1], cfg.spatial_channels, 1), nn.ReLU(inplace=True),
            nn.Flatten(), _mlp(cfg.spatial_channels * h * w, cfg.head_dim, n_facts))

    def freeze_trunk(self) -> None:
        """Train only the affordance head from here on: every other weight keeps its value
        and every other module stays in eval mode (BatchNorm statistics too)."""
        if self.affordance_head is None:
            raise ValueError("freeze_trunk needs an affordance head: name the facts in "
                             "affordances")
        for name, p in self.named_parameters():
            p.requires_grad_(name.startswith("affordance_head."))
        self._frozen = True
        self.train(self.training)

    def train(self, mode: bool = True) -> TgcpNet:
        super().train(mode)
        if self._frozen:
            for name, module in self.named_children():
                if name != "affordance_head":
                    module.eval()
        return self

    def _encode(self, image: torch.Tensor, speed: torch.Tensor, command: torch.Tensor,
                target_point: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """Checked inputs -> feature map, its mean, measurement embedding, scaled target."""
        cfg = self.cfg
        expected = (3 * cfg.frames, cfg.image_height, cfg.image_width)
        if image.dim() != 4 or tuple(image.shape[1:]) != expected:
            raise ValueError(f"image shape {tuple(image.shape)} != [B, {expected[0]}, "
                             f"{cfg.image_height}, {cfg.image_width}]")
        if command.dtype.is_floating_point:
            raise ValueError(f"command must be an integer tensor, got {command.dtype}")
        if bool(((command < 1) | (command > N_COMMANDS)).any()):
            raise ValueError(f"command values must be RoadOption 1..{N_COMMANDS}")
        x = image.float() / 255.0 if image.dtype == torch.uint8 else image.float()
        speed = speed.float().reshape(-1)
        tp = target_point.float() / cfg.target_scale
        fmap, pooled = self.encoder(x)
        meas = self.measurements(torch.cat(
            [speed[:, None] / cfg.speed_scale, F.one_hot(command - 1, N_COMMANDS).float(), tp], 1))
        return fmap, pooled, meas, tp

    def _joint_features(self, fmap: torch.Tensor, meas: torch.Tensor
                        ) -> tuple[torch.Tensor, torch.Tensor]:
        """Trajectory feature r^traj and the first control feature, each [B, feature_dim]."""
        j_traj = self.join_traj(torch.cat([self.spatial(fmap), meas], 1))
        return j_traj, self.join_ctrl(torch.cat([self.init_att(meas, fmap), meas], 1))

    def facts(self, image: torch.Tensor, speed: torch.Tensor, command: torch.Tensor,
              target_point: torch.Tensor) -> torch.Tensor:
        """The scene-fact heads' output alone, ``[B, len(affordances)]`` float (what
        :meth:`forward` returns as ``affordances``): the encoder and what the heads read, none
        of the decoders, which is all a head trained on the frozen trunk needs. Inputs as
        :meth:`forward`."""
        if self.affordance_head is None:
            raise ValueError("facts needs an affordance head: name the facts in affordances")
        fmap, _, meas, _ = self._encode(image, speed, command, target_point)
        return self._facts(fmap, meas)

    def _facts(self, fmap: torch.Tensor, meas: torch.Tensor,
               joint: tuple[torch.Tensor, torch.Tensor] | None = None) -> torch.Tensor:
        """The heads on what ``affordance_source`` names: the map, or the two joint features
        (``joint``, computed here when not given)."""
        if self.cfg.affordance_source == "map":
            return self.affordance_head(fmap)
        return self.affordance_head(torch.cat(joint or self._joint_features(fmap, meas), 1))

    def forward(self, image: torch.Tensor, speed: torch.Tensor, command: torch.Tensor,
                target_point: torch.Tensor, future: bool = True) -> dict[str, torch.Tensor]:
        """``future=False`` decodes the current control step only (``alpha``, ``beta`` and
        ``ctrl_features`` of length 1): what an agent acting now reads, without the future
        steps that only training's loss needs. The same values to float rounding (an
        elementwise kernel may round the last bit by the length of what it maps)."""
        cfg = self.cfg
        fmap, pooled, meas, tp = self._encode(image, speed, command, target_point)
        out: dict[str, torch.Tensor] = {"speed": self.speed_head(pooled).squeeze(1)}
        j_traj, feat = self._joint_features(fmap, meas)
        out["traj_feature"] = j_traj
        out["value_traj"] = self.value_traj(j_traj).squeeze(1)
        facts: list[torch.Tensor] = []  # extra decoder inputs; none keeps the hot path as it was
        if self.affordance_head is not None:
            out["affordances"] = self._facts(fmap, meas, (j_traj, feat))
            if cfg.affordance_inputs:
                facts.append(out["affordances"].detach())
        wp = torch.zeros_like(tp)
        hid = j_traj
        waypoints, traj_hidden = [], []
        for _ in range(cfg.n_waypoints):
            hid = self.decoder_traj(torch.cat([wp / cfg.target_scale, tp, *facts], 1), hid)
            wp = wp + self.output_traj(hid)
            waypoints.append(wp)
            traj_hidden.append(hid)
        out["waypoints"] = torch.stack(waypoints, 1)
        out["traj_hidden"] = torch.stack(traj_hidden, 1)

        out["value_ctrl"] = self.value_ctrl(feat).squeeze(1)
        params = self.policy_head(feat)
        features, all_params = [feat], [params]
        hid = torch.zeros_like(feat)
        for i in range(cfg.n_future_ctrl if future else 0):
            hid = self.decoder_ctrl(torch.cat([feat, _beta_params(params), *facts], 1), hid)
            attended = self.wp_att(torch.cat([hid, traj_hidden[i]], 1), fmap)
            feat = feat + self.output_ctrl(self.merge(torch.cat([hid, attended], 1)))
            params = self.policy_head(feat)
            features.append(feat)
            all_params.append(params)
        ab = _beta_params(torch.stack(all_params, 1))
        out["alpha"], out["beta"] = ab[..., :N_ACTIONS], ab[..., N_ACTIONS:]
        out["ctrl_features"] = torch.stack(features, 1)
        return out


class ActingNet(nn.Module):
    """What an agent acting now reads of :class:`TgcpNet`, as a tuple (traceable).

    Input: as :meth:`TgcpNet.forward`. Output: ``waypoints`` [B, n_waypoints, 2] [m];
    ``alpha``, ``beta`` [B, 2] of the current control step; ``facts`` [B, len(affordances)]
    ([B, 0] without a head), in the units the heads were trained in.
    """

    def __init__(self, net: TgcpNet):
        super().__init__()
        self.net = net

    def forward(self, image: torch.Tensor, speed: torch.Tensor, command: torch.Tensor,
                target_point: torch.Tensor) -> tuple[torch.Tensor, ...]:
        out = self.net(image, speed, command, target_point, future=False)
        facts = out.get("affordances", out["waypoints"].new_zeros(len(image), 0))
        return out["waypoints"], out["alpha"][:, 0], out["beta"][:, 0], facts


def optimized_for_inference(net: TgcpNet, image_shape: tuple[int, int, int]) -> nn.Module:
    """:class:`ActingNet` of ``net`` (eval mode) traced at batch 1 on frames of
    ``image_shape`` [C, H, W] (uint8), frozen and optimised for inference: weights become
    constants, conv + ReLU fuse, the convs run as oneDNN kernels where torch has them. The
    same outputs to float rounding (about 1e-5 on the shipped checkpoint), in about 3/4 of
    the eager agent's time per slot at batch 1 (docs/learning)."""
    import warnings

    example = (torch.zeros((1, *image_shape), dtype=torch.uint8), torch.zeros(1),
               torch.full((1,), N_COMMANDS, dtype=torch.int64), torch.zeros(1, 2))
    with warnings.catch_warnings(), torch.no_grad():
        # the input checks are Python branches the trace drops: the caller's inputs are valid
        warnings.simplefilter("ignore", torch.jit.TracerWarning)
        # torch 2.13 deprecates torch.jit for torch.compile, which needs a C++ toolchain and
        # compiles in every worker process; the pinned torch runs this pass, needing neither
        warnings.filterwarnings("ignore", r"`torch\.jit\.\w+` is deprecated", DeprecationWarning)
        traced = torch.jit.trace(ActingNet(net).eval(), example, check_trace=False)
        return torch.jit.optimize_for_inference(torch.jit.freeze(traced))


def join_fact_heads(parts: list[tuple[TgcpNet, tuple[str, ...]]]) -> TgcpNet:
    """One network with the parts' heads that predict a named fact, each cut to those facts.

    Every part is a network with scene-fact heads (one, or several joined before) and the
    same trunk (each weight outside the heads equal: heads trained on one frozen trunk); of
    each part's heads, those predicting a named fact keep the output rows of the named
    facts, the others are left out. The result has the facts in the order the heads are
    kept (``affordances``), a head each (``affordance_heads``): its outputs equal the
    parts' for those facts, and everything else equals the trunk's.
    """
    if not parts:
        raise ValueError("join_fact_heads needs at least one (network, facts) part")
    first = parts[0][0]

    def trunk(net: TgcpNet) -> dict[str, torch.Tensor]:
        return {k: v for k, v in net.state_dict().items() if not k.startswith("affordance_head.")}

    shared, state, names, sizes = trunk(first), {}, [], []
    for i, (net, facts) in enumerate(parts):
        cfg = net.cfg
        if net.affordance_head is None or cfg.affordance_inputs:
            raise ValueError(f"part {i} must have scene-fact heads that feed nothing "
                             "(affordances set, affordance_inputs off)")
        if cfg.affordance_source != first.cfg.affordance_source:
            raise ValueError(f"part {i} reads {cfg.affordance_source}, part 0 "
                             f"{first.cfg.affordance_source}: heads of one network share it")
        absent = [f for f in facts if f not in cfg.affordances]
        if not facts or absent:
            raise ValueError(f"part {i} names {list(facts)}; its heads predict "
                             f"{list(cfg.affordances)}")
        own = trunk(net)
        differ = [k for k in shared if k not in own or not torch.equal(own[k], shared[k])]
        if differ or own.keys() != shared.keys():
            raise ValueError(f"part {i} has another trunk than part 0 (at "
                             f"{(differ or sorted(own.keys() ^ shared.keys()))[0]}): join heads "
                             "trained on the same frozen trunk")
        heads = (list(net.affordance_head.heads) if cfg.affordance_heads
                 else [net.affordance_head])
        start = 0
        for head_net, n in zip(heads, cfg.affordance_heads or (len(cfg.affordances),),
                               strict=True):
            own_facts = cfg.affordances[start:start + n]
            start += n
            rows = [j for j, f in enumerate(own_facts) if f in facts]
            if not rows:
                continue
            head = {k: v.clone() for k, v in head_net.state_dict().items()}
            *_, out_w, out_b = head  # the output layer: its weight and bias come last
            head[out_w], head[out_b] = head[out_w][rows], head[out_b][rows]
            state.update({f"affordance_head.heads.{len(sizes)}.{k}": v for k, v in head.items()})
            names += [own_facts[j] for j in rows]
            sizes.append(len(rows))
    if len(set(names)) != len(names):
        raise ValueError(f"the parts name a fact twice: {names}")
    joined = TgcpNet(replace(first.cfg, affordances=tuple(names), affordance_heads=tuple(sizes)))
    joined.load_state_dict({**shared, **state})
    return joined.eval()


def _beta_params(raw: torch.Tensor) -> torch.Tensor:
    # softplus + 1 keeps both parameters > 1: a unimodal Beta whose mode exists
    return F.softplus(raw) + 1.0


def beta_to_action(alpha: torch.Tensor, beta: torch.Tensor, kind: str = "mean") -> torch.Tensor:
    """Point estimate of Beta-distributed actions, mapped from [0, 1] to [-1, 1].

    Input
    -----
    alpha, beta : [..., 2], float, > 0
        Beta parameters of (steer, acceleration).
    kind : str
        ``"mean"`` (alpha / (alpha + beta)) or ``"mode"`` ((alpha - 1) / (alpha + beta - 2),
        falling back to the mean where both are too close to 1 for a stable mode).

    Output
    ------
    [..., 2], float in [-1, 1]: steer (> 0 right) and acceleration (> 0 throttle, < 0 brake).
    """
    mean = alpha / (alpha + beta)
    if kind == "mean":
        u = mean
    elif kind == "mode":
        denom = alpha + beta - 2.0
        ok = (alpha > 1.0) & (beta > 1.0) & (denom > 1e-3)
        u = torch.where(ok, (alpha - 1.0) / denom.clamp_min(1e-3), mean)
    else:
        raise ValueError(f"kind must be 'mean' or 'mode', got {kind!r}")
    return 2.0 * u.clamp(0.0, 1.0) - 1.0


def _beta_nll(alpha: torch.Tensor, beta: torch.Tensor, action: torch.Tensor,
              eps: float) -> torch.Tensor:
    u = ((action + 1.0) / 2.0).clamp(eps, 1.0 - eps)
    return -torch.distributions.Beta(alpha, beta).log_prob(u)


REQUIRED_TARGETS = ("waypoints", "action", "future_actions", "future_mask", "speed")


def tgcp_loss(out: dict[str, torch.Tensor], batch: dict[str, torch.Tensor],
              weights: TgcpLossWeights | None = None) -> dict[str, torch.Tensor]:
    """TCP's training loss: waypoint L1, Beta NLL of the expert actions, speed, value, features.

    Input
    -----
    out : dict
        Output of :class:`TgcpNet`.
    batch : dict
        Targets. Required: ``waypoints`` [B, n_waypoints, 2] expert future positions [m] (ego
        frame); ``action`` [B, 2] expert (steer, acceleration) in [-1, 1]; ``future_actions``
        [B, n_future_ctrl, 2] the same for the next slots; ``future_mask`` [B, n_future_ctrl]
        bool, False past the episode's end; ``speed`` [B] measured speed [m/s]. Optional:
        ``value`` [B]; ``traj_feature`` [B, feature_dim]; ``ctrl_features``
        [B, 1 + n_future_ctrl, feature_dim]; ``affordances`` [B, n] scene facts, scaled as
        the head is to predict them (needs ``out["affordances"]``). Our expert has no value
        or latent features (unlike Roach in TCP): those terms are skipped when their keys are
        absent.
    weights : TgcpLossWeights or None
        Defaults to the paper's weights.

    Output
    ------
    dict of scalar tensors: ``total`` and the unweighted terms ``wp``, ``ctrl``,
    ``ctrl_future``, ``speed``, plus ``value``, ``feat_traj``, ``feat_ctrl``, ``affordance``
    (mean squared error) when their targets are present. The Beta NLL is unbounded below, so
    ``total`` can become negative.
    """
    w = weights or TgcpLossWeights()
    missing = [k for k in REQUIRED_TARGETS if k not in batch]
    if missing:
        raise ValueError(f"batch lacks targets {missing}")
    alpha, beta = out["alpha"], out["beta"]
    wp_target = batch["waypoints"].float()
    if wp_target.shape != out["waypoints"].shape:
        raise ValueError(f"waypoints target {tuple(wp_target.shape)} != prediction "
                         f"{tuple(out['waypoints'].shape)}")
    terms = {"wp": F.l1_loss(out["waypoints"], wp_target)}
    terms["ctrl"] = _beta_nll(alpha[:, 0], beta[:, 0], batch["action"].float(),
                              w.beta_eps).sum(-1).mean()
    future = _beta_nll(alpha[:, 1:], beta[:, 1:], batch["future_actions"].float(),
                       w.beta_eps).sum(-1)  # [B, n_future_ctrl]
    mask = batch["future_mask"].to(future.dtype)
    terms["ctrl_future"] = (future * mask).sum() / mask.sum().clamp_min(1.0)
    terms["speed"] = F.l1_loss(out["speed"], batch["speed"].float())

    traj = terms["wp"]
    ctrl = terms["ctrl"] + w.ctrl_future * terms["ctrl_future"]
    aux = w.speed * terms["speed"]
    if "value" in batch:
        v = batch["value"].float()
        terms["value"] = 0.5 * (F.mse_loss(out["value_traj"], v) + F.mse_loss(out["value_ctrl"], v))
        aux = aux + w.value * terms["value"]
    if "affordances" in batch:
        if "affordances" not in out:
            raise ValueError("batch has affordance targets but the network has no affordance "
                             "head (TgcpNetConfig.affordances is empty)")
        terms["affordance"] = _fact_error(out["affordances"], batch["affordances"])
        aux = aux + w.affordance * terms["affordance"]
    if "traj_feature" in batch:
        terms["feat_traj"] = F.mse_loss(out["traj_feature"], batch["traj_feature"].float())
        traj = traj + w.feat * terms["feat_traj"]
    if "ctrl_features" in batch:
        terms["feat_ctrl"] = F.mse_loss(out["ctrl_features"], batch["ctrl_features"].float())
        ctrl = ctrl + w.feat * terms["feat_ctrl"]
    terms["total"] = w.traj * traj + w.ctrl * ctrl + w.aux * aux
    return terms


def _fact_error(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    target = target.float()
    if target.shape != pred.shape:
        raise ValueError(f"affordances target {tuple(target.shape)} != prediction "
                         f"{tuple(pred.shape)}")
    return F.mse_loss(pred.float(), target)


def fact_loss(facts: torch.Tensor, batch: dict[str, torch.Tensor],
              weights: TgcpLossWeights | None = None) -> dict[str, torch.Tensor]:
    """:func:`tgcp_loss` of a network whose only trainable weights are its scene-fact heads
    (:meth:`TgcpNet.freeze_trunk`), from :meth:`TgcpNet.facts` alone: ``affordance`` (mean
    squared error against ``batch["affordances"]`` [B, n]) and ``total``, its weighted term.
    Every other term of ``tgcp_loss`` is constant in the heads' weights, so both give the heads
    the same gradient."""
    w = weights or TgcpLossWeights()
    error = _fact_error(facts, batch["affordances"])
    return {"affordance": error, "total": w.aux * w.affordance * error}
