"""The TGCP network (TCP, Wu et al. 2022) sized for a CPU, its losses and its Beta action head.

Tensors in, tensors out: no controller state, no device placement, no I/O. The agent owns the
controller on the waypoints and the branch fusion (:mod:`.controller`) and moving frames to
tensors.

Action convention of the control branch: two Beta-distributed actions per step, index 0 the
steer and index 1 the acceleration, both sampled in [0, 1] and mapped affinely to [-1, 1]
(acceleration > 0 is throttle, < 0 is brake, as TCP).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .config import TgcpLossWeights, TgcpNetConfig

N_COMMANDS = 4  # CARLA RoadOption 1 LEFT, 2 RIGHT, 3 STRAIGHT, 4 LANEFOLLOW
N_ACTIONS = 2  # steer, acceleration


def _mlp(n_in: int, n_hidden: int, n_out: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(n_in, n_hidden), nn.ReLU(inplace=True),
                         nn.Linear(n_hidden, n_out))


class ImageEncoder(nn.Module):
    """Strided conv stack: frame -> feature map and its spatial mean.

    Input
    -----
    image : [B, 3, H, W], float32 in [0, 1]

    Output
    ------
    fmap : [B, C, h, w], float32 with ``C = channels[-1]`` and ``(h, w) = cfg.feature_size()``
    pooled : [B, C], float32
    """

    def __init__(self, cfg: TgcpNetConfig):
        super().__init__()
        layers: list[nn.Module] = []
        c_in = 3
        for c_out, s in zip(cfg.channels, cfg.strides, strict=True):
            layers += [nn.Conv2d(c_in, c_out, 3, stride=s, padding=1, bias=False),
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


class TgcpNet(nn.Module):
    """TCP's two-branch network: GRU waypoint decoder and trajectory-guided control GRU.

    Parameters
    ----------
    cfg : TgcpNetConfig
        Sizes; validated here (``ValueError`` when inconsistent).

    Input
    -----
    image : [B, 3, H, W], uint8 in [0, 255] or float in [0, 1]
        Camera frame (RGB), H, W as in the config.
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
        ``affordances`` [B, len(affordances)]: the auxiliary head's scene facts, in the
        units it was trained in (only with ``cfg.affordances``).
    """

    def __init__(self, cfg: TgcpNetConfig):
        super().__init__()
        cfg.validate()
        self.cfg = cfg
        c = cfg.channels[-1]
        h, w = cfg.feature_size()
        d, m, k = cfg.feature_dim, cfg.measurement_dim, cfg.head_dim
        n_beta = 2 * N_ACTIONS

        self.encoder = ImageEncoder(cfg)
        self.measurements = _mlp(1 + N_COMMANDS + 2, m, m)
        self.speed_head = _mlp(c, k, 1)

        self.spatial = nn.Sequential(
            nn.Conv2d(c, cfg.spatial_channels, 1), nn.ReLU(inplace=True), nn.Flatten(),
            nn.Linear(cfg.spatial_channels * h * w, c), nn.ReLU(inplace=True))
        self.join_traj = nn.Sequential(_mlp(c + m, d, d), nn.ReLU(inplace=True))
        self.value_traj = _mlp(d, k, 1)
        # input: current waypoint and target point, both scaled by target_scale
        self.decoder_traj = nn.GRUCell(2 + 2, d)
        self.output_traj = _mlp(d, k, 2)

        self.init_att = SpatialAttention(m, k, h * w)
        self.join_ctrl = nn.Sequential(_mlp(c + m, d, d), nn.ReLU(inplace=True))
        self.value_ctrl = _mlp(d, k, 1)
        self.policy_head = _mlp(d, k, n_beta)
        # input: previous control feature and its Beta parameters (TCP feeds mu and sigma)
        self.decoder_ctrl = nn.GRUCell(d + n_beta, d)
        self.wp_att = SpatialAttention(2 * d, k, h * w)
        self.merge = _mlp(d + c, d, d)
        self.output_ctrl = _mlp(d, d, d)
        self.affordance_head = self._fact_head(len(cfg.affordances)) if cfg.affordances else None

    def _fact_head(self, n_facts: int) -> nn.Sequential:
        cfg = self.cfg
        if cfg.affordance_source == "features":
            return _mlp(2 * cfg.feature_dim, cfg.head_dim, n_facts)
        h, w = cfg.feature_size()
        return nn.Sequential(
            nn.Conv2d(cfg.channels[-1], cfg.spatial_channels, 1), nn.ReLU(inplace=True),
            nn.Flatten(), _mlp(cfg.spatial_channels * h * w, cfg.head_dim, n_facts))

    def _frame_features(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Checked frame -> feature map and its mean (what a subclass reading another input
        than the camera frame replaces)."""
        cfg = self.cfg
        expected = (3, cfg.image_height, cfg.image_width)
        if image.dim() != 4 or tuple(image.shape[1:]) != expected:
            raise ValueError(f"image shape {tuple(image.shape)} != [B, {expected[0]}, "
                             f"{cfg.image_height}, {cfg.image_width}]")
        return self.encoder(image.float() / 255.0 if image.dtype == torch.uint8
                            else image.float())

    def _encode(self, image: torch.Tensor, speed: torch.Tensor, command: torch.Tensor,
                target_point: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """Checked inputs -> feature map, its mean, measurement embedding, scaled target."""
        cfg = self.cfg
        if command.dtype.is_floating_point:
            raise ValueError(f"command must be an integer tensor, got {command.dtype}")
        if bool(((command < 1) | (command > N_COMMANDS)).any()):
            raise ValueError(f"command values must be RoadOption 1..{N_COMMANDS}")
        speed = speed.float().reshape(-1)
        tp = target_point.float() / cfg.target_scale
        fmap, pooled = self._frame_features(image)
        meas = self.measurements(torch.cat(
            [speed[:, None] / cfg.speed_scale, F.one_hot(command - 1, N_COMMANDS).float(), tp], 1))
        return fmap, pooled, meas, tp

    def _joint_features(self, fmap: torch.Tensor, meas: torch.Tensor
                        ) -> tuple[torch.Tensor, torch.Tensor]:
        """Trajectory feature r^traj and the first control feature, each [B, feature_dim]."""
        j_traj = self.join_traj(torch.cat([self.spatial(fmap), meas], 1))
        return j_traj, self.join_ctrl(torch.cat([self.init_att(meas, fmap), meas], 1))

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
        if self.affordance_head is not None:
            source = fmap if cfg.affordance_source == "map" else torch.cat([j_traj, feat], 1)
            out["affordances"] = self.affordance_head(source)
        wp = torch.zeros_like(tp)
        hid = j_traj
        waypoints, traj_hidden = [], []
        for _ in range(cfg.n_waypoints):
            hid = self.decoder_traj(torch.cat([wp / cfg.target_scale, tp], 1), hid)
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
            hid = self.decoder_ctrl(torch.cat([feat, _beta_params(params)], 1), hid)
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
    """What an agent reads of :class:`TgcpNet` each slot, as a tuple (traceable).

    Input: as :meth:`TgcpNet.forward`. Output: ``waypoints`` [B, n_waypoints, 2] [m];
    ``alpha``, ``beta`` [B, steps, 2] of the control steps decoded: the current one, and
    with ``future`` every future one too.
    """

    def __init__(self, net: TgcpNet, future: bool = False):
        super().__init__()
        self.net, self.future = net, future

    def forward(self, first: torch.Tensor, speed: torch.Tensor, command: torch.Tensor,
                target_point: torch.Tensor) -> tuple[torch.Tensor, ...]:
        out = self.net(first, speed, command, target_point, future=self.future)
        return out["waypoints"], out["alpha"], out["beta"]


def acting_net(net: TgcpNet, first: torch.Tensor, future: bool = False,
               optimize: bool = True) -> nn.Module:
    """:class:`ActingNet` of ``net`` (eval mode); with ``optimize``, traced at batch 1 on
    ``first`` (an example of the network's first input, ``[1, ...]``: a uint8 frame, or a
    latent), frozen and optimised for inference: weights become constants, conv + ReLU fuse,
    the convs run as oneDNN kernels where torch has them. The same outputs to float rounding
    (about 1e-5 on the shipped TGCP), in about 3/4 of the eager agent's time per slot at
    batch 1 (docs/learning)."""
    acting = ActingNet(net, future).eval()
    if not optimize:
        return acting
    example = (first, torch.zeros(1), torch.full((1,), N_COMMANDS, dtype=torch.int64),
               torch.zeros(1, 2))
    return _traced(acting, example)


def _traced(module: nn.Module, example: tuple[torch.Tensor, ...]) -> nn.Module:
    """``module`` (eval mode) traced on ``example``, frozen and optimised for inference."""
    import warnings

    with warnings.catch_warnings(), torch.no_grad():
        # the input checks are Python branches the trace drops: the caller's inputs are valid
        warnings.simplefilter("ignore", torch.jit.TracerWarning)
        # torch 2.13 deprecates torch.jit for torch.compile, which needs a C++ toolchain and
        # compiles in every worker process; the pinned torch runs this pass, needing neither
        warnings.filterwarnings("ignore", r"`torch\.jit\.\w+` is deprecated", DeprecationWarning)
        trace = torch.jit.trace(module, example, check_trace=False)
        return torch.jit.optimize_for_inference(torch.jit.freeze(trace))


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
        target = batch["affordances"].float()
        if target.shape != out["affordances"].shape:
            raise ValueError(f"affordances target {tuple(target.shape)} != prediction "
                             f"{tuple(out['affordances'].shape)}")
        terms["affordance"] = F.mse_loss(out["affordances"].float(), target)
        aux = aux + w.affordance * terms["affordance"]
    if "traj_feature" in batch:
        terms["feat_traj"] = F.mse_loss(out["traj_feature"], batch["traj_feature"].float())
        traj = traj + w.feat * terms["feat_traj"]
    if "ctrl_features" in batch:
        terms["feat_ctrl"] = F.mse_loss(out["ctrl_features"], batch["ctrl_features"].float())
        ctrl = ctrl + w.feat * terms["feat_ctrl"]
    terms["total"] = w.traj * traj + w.ctrl * ctrl + w.aux * aux
    return terms
