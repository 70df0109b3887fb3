"""Geometry tokens for policies: a grounding layer and a token subscriber.

    from magp_ros.policy import MetricGrounding, TokenSubscriber

    ground = MetricGrounding(dim_policy=512, dim_geo=132, heads=8)
    h = ground(h_vl, h_geo, view_mask)      # (B,L,512); identity until trained

    sub = TokenSubscriber(node)             # inside any rclpy node
    stamp_ns, tokens, poses = sub.latest()  # tokens torch (V,T,C), poses (V,4,4) or None

MAGP tokens (topic ``magp/tokens``) are (V, T, C): per view a camera token then one token per
image patch; channels are C-4 learned features followed by 4 metric anchor channels (x, y, z)
of the patch centre in the world frame and its depth, in metres (camera token: camera
centre, depth 0).

Only ``TokenSubscriber`` needs rclpy, and imports it when constructed.
"""
from __future__ import annotations

import threading
from collections import deque
from typing import NamedTuple

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

import msg_adapters

METRIC_CHANNELS = 4  # (x, y, z, depth) in metres, the last channels of a MAGP token


class GeoMemory(NamedTuple):
    """Projected geometry tokens (see ``MetricGrounding.memory``)."""
    k: torch.Tensor                 # (B, heads, N, dim_head)
    v: torch.Tensor
    attn_mask: torch.Tensor | None  # (B,1,1,N) bool, True = attend
    empty: torch.Tensor | None      # (B,) bool: samples with no view at all


class MetricGrounding(nn.Module):
    """Residual cross-attention from policy tokens to geometry tokens:

        H_fuse = H_vl + CrossAttn(Q = LN(H_vl) W_Q, K = G W_K, V = G W_V) W_O

    with G the geometry tokens, their learned channels layer-normed and the last
    ``metric_channels`` (metres) passed through unnormalised, so a metre stays a metre.
    W_O starts at zero: a fresh module returns ``h_vl`` exactly, and the policy behaves as
    before until the layer is trained.

    forward(h_vl (B,L,Dp), h_geo (B,V,T,Dg) or (B,N,Dg), view_mask (B,V) bool, True = view
    present; None = all present; only with 4-D h_geo) -> (B,L,Dp). A sample whose views are
    all masked gets no update (exactly ``h_vl``), not NaN. ``memory(h_geo, view_mask)``
    projects the tokens once for several calls (pass it in place of h_geo).
    """

    def __init__(self, dim_policy, dim_geo, heads=8, dim_head=None, metric_channels=METRIC_CHANNELS,
                 dropout=0.0):
        super().__init__()
        dim_policy, dim_geo, heads = int(dim_policy), int(dim_geo), int(heads)
        if dim_policy < 1 or dim_geo < 1 or heads < 1:
            raise ValueError(f'dim_policy, dim_geo and heads must be >= 1, got {dim_policy}, {dim_geo}, {heads}')
        if not 0 <= metric_channels <= dim_geo:
            raise ValueError(f'metric_channels must be in 0..dim_geo={dim_geo}, got {metric_channels}')
        if dim_head is None:
            if dim_policy % heads:
                raise ValueError(f'dim_policy={dim_policy} is not divisible by heads={heads}; give dim_head')
            dim_head = dim_policy // heads
        self.dim_policy, self.dim_geo, self.heads, self.dim_head = dim_policy, dim_geo, heads, int(dim_head)
        self.metric_channels = int(metric_channels)
        inner = heads * self.dim_head
        n_feat = dim_geo - self.metric_channels
        self.norm_q = nn.LayerNorm(dim_policy)
        self.norm_geo = nn.LayerNorm(n_feat) if n_feat else nn.Identity()
        self.to_q = nn.Linear(dim_policy, inner, bias=False)
        self.to_kv = nn.Linear(dim_geo, 2 * inner, bias=False)
        self.to_out = nn.Linear(inner, dim_policy)
        self.dropout = float(dropout)
        nn.init.zeros_(self.to_out.weight)
        nn.init.zeros_(self.to_out.bias)

    def _flatten(self, h_geo, view_mask):
        b = h_geo.shape[0]
        if h_geo.dim() == 4:
            _, v, t, _ = h_geo.shape
            key_mask = None
            if view_mask is not None:
                view_mask = torch.as_tensor(view_mask, device=h_geo.device)
                if view_mask.shape != (b, v):
                    raise ValueError(f'view_mask shape {tuple(view_mask.shape)} does not match h_geo (B,V)=({b}, {v})')
                key_mask = view_mask.to(torch.bool)[:, :, None].expand(b, v, t).reshape(b, v * t)
            return h_geo.reshape(b, v * t, -1), key_mask
        if h_geo.dim() == 3:
            if view_mask is not None:
                raise ValueError('view_mask needs h_geo as (B,V,T,Dg); for (B,N,Dg) tokens drop missing ones instead')
            return h_geo, None
        raise ValueError(f'h_geo must be (B,V,T,Dg) or (B,N,Dg), got shape {tuple(h_geo.shape)}')

    def memory(self, h_geo, view_mask=None):
        """Keys and values of the geometry tokens, to reuse across calls (a policy that runs
        several steps per observation, e.g. denoising or action chunks, projects the tokens
        once): ``mem = ground.memory(h_geo, mask); ground(h_vl, mem)``."""
        if h_geo.shape[-1] != self.dim_geo:
            raise ValueError(f'h_geo must be (B,...,{self.dim_geo}), got shape {tuple(h_geo.shape)}')
        g, key_mask = self._flatten(h_geo, view_mask)
        b = g.shape[0]
        empty = None
        if key_mask is not None:
            if bool(key_mask.all()):
                key_mask = None        # nothing missing: the unmasked (faster) attention
            else:
                # whatever fills a missing view (zeros, NaN) must not reach the sums (0 * NaN = NaN)
                g = g.masked_fill(~key_mask[..., None], 0.0)
                empty = ~key_mask.any(1)                                                 # (B,)
                if b == 1 and not bool(empty[0]):
                    g, key_mask = g[:, key_mask[0]], None     # drop the missing keys outright
                else:
                    # an all-masked row would softmax to NaN; let it attend anywhere, then drop it
                    key_mask = key_mask | empty[:, None]
        m = self.metric_channels
        g = torch.cat([self.norm_geo(g[..., :self.dim_geo - m]), g[..., self.dim_geo - m:]], -1) if m else self.norm_geo(g)
        k, v = self.to_kv(g).view(b, g.shape[1], 2, self.heads, self.dim_head).permute(2, 0, 3, 1, 4)   # (B,h,N,d)
        attn_mask = None if key_mask is None else key_mask[:, None, None, :]
        return GeoMemory(k, v, attn_mask, empty if empty is not None and bool(empty.any()) else None)

    def forward(self, h_vl, h_geo, view_mask=None):
        """h_vl (B,L,Dp); h_geo (B,V,T,Dg), (B,N,Dg) or a ``memory()``; -> (B,L,Dp)."""
        if h_vl.dim() != 3 or h_vl.shape[-1] != self.dim_policy:
            raise ValueError(f'h_vl must be (B,L,{self.dim_policy}), got shape {tuple(h_vl.shape)}')
        mem = h_geo if isinstance(h_geo, GeoMemory) else self.memory(h_geo, view_mask)
        b = h_vl.shape[0]
        if mem.k.shape[0] != b:
            raise ValueError(f'h_geo has batch {mem.k.shape[0]}, h_vl has {b}')
        q = self.to_q(self.norm_q(h_vl)).view(b, -1, self.heads, self.dim_head).transpose(1, 2)  # (B,h,L,d)
        out = F.scaled_dot_product_attention(q, mem.k, mem.v, attn_mask=mem.attn_mask,
                                             dropout_p=self.dropout if self.training else 0.0)
        out = self.to_out(out.transpose(1, 2).reshape(b, -1, self.heads * self.dim_head))
        if mem.empty is not None:
            out = out.masked_fill(mem.empty[:, None, None], 0.0)
        return h_vl + out


class TokenSubscriber:
    """Subscribes to MAGP geometry tokens (and the camera poses of the same input set).

    tokens: sensor_msgs/PointCloud2 on ``topic`` (height = views, width = tokens per view, one
    FLOAT32 field ``token``, count = channels); poses: geometry_msgs/PoseArray on
    ``poses_topic`` (None: don't subscribe), one pose per view. Poses are paired with tokens by
    equal stamp; a token message whose poses haven't arrived is handed over when they do, or
    with ``poses=None`` when the next token message arrives first.

    ``callback(stamp_ns, tokens, poses)`` (optional) runs in the executor thread; ``latest()``
    returns the newest ``(stamp_ns, tokens, poses)`` or None, from any thread. tokens: torch
    float32 (V,T,C) on ``device`` (its own memory); poses: float64 ndarray (V,4,4) or None.
    The number of views may change from message to message. Malformed messages are logged
    (throttled) and skipped. ``frame_id``: the frame of the latest accepted tokens (the node's
    world_frame, or camera 0's optical frame when it knew no pose).
    """

    def __init__(self, node, topic='magp/tokens', poses_topic='magp/poses', callback=None, qos=None,
                 device='cpu', pose_cache=30):
        from geometry_msgs.msg import PoseArray
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import PointCloud2

        if qos is None:
            # BEST_AVAILABLE: reliable from a reliable publisher, best effort from the other kind
            qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5,
                             reliability=ReliabilityPolicy.BEST_AVAILABLE,
                             durability=DurabilityPolicy.VOLATILE)
        self.node = node
        self.topic = topic
        self.poses_topic = poses_topic
        self.callback = callback
        self.device = torch.device(device)
        self.frame_id = None
        self.received = 0       # token messages accepted
        self.rejected = 0       # token or pose messages refused as malformed
        self._lock = threading.Lock()
        self._latest = None
        self._pending = None    # (stamp_ns, tokens) waiting for its poses
        self._poses = deque(maxlen=int(pose_cache))     # (stamp_ns, (V,4,4))
        self._sub = node.create_subscription(PointCloud2, topic, self._on_tokens, qos)
        self._pose_sub = None
        if poses_topic:
            self._pose_sub = node.create_subscription(PoseArray, poses_topic, self._on_poses, qos)

    def latest(self):
        """(stamp_ns, tokens (V,T,C) torch, poses (V,4,4) ndarray or None), or None before the
        first message."""
        with self._lock:
            return self._latest

    def destroy(self):
        self.node.destroy_subscription(self._sub)
        if self._pose_sub is not None:
            self.node.destroy_subscription(self._pose_sub)

    # ------------------------------------------------------------------ callbacks
    def _warn(self, topic, exc):
        self.rejected += 1
        self.node.get_logger().warning(f'{topic}: skipping message: {exc}', throttle_duration_sec=5.0)

    def _on_tokens(self, msg):
        try:
            stamp = msg_adapters.stamp_to_ns(msg.header.stamp)
            arr = msg_adapters.tokens_from_msg(msg)
            if not np.isfinite(arr).all():
                raise msg_adapters.MessageFormatError('tokens contain NaN or Inf')
        except (msg_adapters.MessageFormatError, ValueError) as exc:
            self._warn(self.topic, exc)
            return
        tokens = torch.from_numpy(np.array(arr, dtype=np.float32, copy=True)).to(self.device)
        self.received += 1
        self.frame_id = str(msg.header.frame_id)
        if not self.poses_topic:
            self._emit(stamp, tokens, None)
            return
        with self._lock:
            poses = self._find_poses(stamp, tokens.shape[0])
            stale, self._pending = self._pending, None
            if poses is None:
                self._pending = (stamp, tokens)
        if stale is not None and self.callback is not None:
            self.callback(stale[0], stale[1], None)     # its poses never came
        if poses is not None:
            self._emit(stamp, tokens, poses)
        else:
            with self._lock:
                self._latest = (stamp, tokens, None)

    def _on_poses(self, msg):
        try:
            stamp = msg_adapters.stamp_to_ns(msg.header.stamp)
            poses = np.stack([msg_adapters.pose_to_matrix(p) for p in msg.poses]) if len(msg.poses) \
                else np.zeros((0, 4, 4))
        except (msg_adapters.MessageFormatError, ValueError) as exc:
            self._warn(self.poses_topic, exc)
            return
        with self._lock:
            self._poses.append((stamp, poses))
            pending = self._pending
            match = pending is not None and pending[0] == stamp
            if match:
                self._pending = None
        if match:
            if poses.shape[0] != pending[1].shape[0]:
                self._warn(self.poses_topic, ValueError(
                    f'{poses.shape[0]} poses for {pending[1].shape[0]} token views at the same stamp'))
                poses = None
            self._emit(pending[0], pending[1], poses)

    def _find_poses(self, stamp, n_views):
        for s, poses in reversed(self._poses):
            if s == stamp:
                if poses.shape[0] != n_views:
                    self.node.get_logger().warning(
                        f'{self.poses_topic}: {poses.shape[0]} poses for {n_views} token views at '
                        f'the same stamp; handing tokens over without poses', throttle_duration_sec=5.0)
                    return None
                return poses
        return None

    def _emit(self, stamp, tokens, poses):
        with self._lock:
            self._latest = (stamp, tokens, poses)
        if self.callback is not None:
            self.callback(stamp, tokens, poses)


__all__ = ['MetricGrounding', 'GeoMemory', 'TokenSubscriber', 'METRIC_CHANNELS']
