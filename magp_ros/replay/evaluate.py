"""Scoring a replay's outputs against the ground truth a bag carries."""

import math
from collections import defaultdict, deque

import numpy as np

from magp_ros.replay.bag_input import IMAGE, NS, _rel


# =============================================================================================
# Evaluation against ground truth (<camera>/gt/depth, gt/poses)
# =============================================================================================

class Evaluator:
    """Matches each processed set with the bag's ground truth and accumulates the metrics of
    `magp_ros.training.eval` (per set, pooling the pixels of all views; then the mean over sets)."""

    GT_WAIT_NS = 2 * NS

    def __init__(self, bag, params):
        self.params = params
        self.cameras = list(params.cameras)
        by_rel = {_rel(t): t for t in bag.topics}
        self.depth_topics = {}
        for cam in self.cameras:
            t = by_rel.get(f'{cam}/gt/depth')
            if t is not None and bag.topics[t] == IMAGE:
                self.depth_topics[t] = cam
        t = by_rel.get('gt/poses')
        self.poses_topic = t if t is not None and bag.topics[t] == \
            'geometry_msgs/msg/PoseArray' else None
        order = bag.custom_data.get('gt_cameras')
        self.gt_order = [c.strip() for c in order.split(',')] if order else list(self.cameras)
        self.missing = [f'{c}/gt/depth' for c in self.cameras
                        if c not in self.depth_topics.values()]
        if self.poses_topic is None:
            self.missing.append('gt/poses')
        unknown = [c for c in self.cameras if c not in self.gt_order]
        if unknown and self.poses_topic is not None:
            self.missing.append(f'gt/poses entries for {unknown}')
        self.gt_depth = {cam: deque(maxlen=64) for cam in self.cameras}  # (stamp, msg)
        self.gt_poses = deque(maxlen=64)
        self.pending = deque()
        self.records = []
        self.unmatched = 0
        self.latest_ns = 0

    @property
    def usable(self):
        return not self.missing

    @property
    def topics(self):
        return list(self.depth_topics) + ([self.poses_topic] if self.poses_topic else [])

    def add_gt(self, topic, msg, log_ns):
        import msg_adapters
        stamp = msg_adapters.stamp_to_ns(msg.header.stamp)
        if topic == self.poses_topic:
            self.gt_poses.append((stamp, msg))
        else:
            self.gt_depth[self.depth_topics[topic]].append((stamp, msg))
        self.latest_ns = max(self.latest_ns, log_ns)
        self._resolve(final=False)

    def add_result(self, input_set, result, log_ns):
        """Keep what the metrics need from a processed set (decoded from its messages)."""
        import msg_adapters
        out = dict(result)
        views = []
        for cam in input_set.cameras:
            depth = msg_adapters.depth_to_metres(out[f'{cam.name}/magp/depth'])
            K = msg_adapters.camera_info_to_intrinsics(out[f'{cam.name}/magp/camera_info'])[0]
            K_gt = None
            if cam.camera_info is not None:
                try:
                    K_gt = msg_adapters.camera_info_to_intrinsics(cam.camera_info)[0]
                except (msg_adapters.MessageFormatError, ValueError):
                    K_gt = None
            views.append((cam.name, cam.stamp_ns, depth, K, K_gt))
        poses = out['magp/poses']
        Ts = [msg_adapters.pose_to_matrix(p) for p in poses.poses]
        self.pending.append((input_set.stamp_ns, views, Ts, poses.header.frame_id))
        self.latest_ns = max(self.latest_ns, log_ns)
        self._resolve(final=False)

    @staticmethod
    def _nearest(buf, stamp, slop):
        best = None
        for s, msg in buf:
            d = abs(s - stamp)
            if d <= slop and (best is None or d < best[0]):
                best = (d, msg)
        return None if best is None else best[1]

    def _resolve(self, final):
        slop = max(self.params.slop_ns, 1_000_000)
        while self.pending:
            stamp, views, Ts, frame = self.pending[0]
            gts = [self._nearest(self.gt_depth[name], s, slop) for name, s, *_ in views]
            pose = self._nearest(self.gt_poses, stamp, slop)
            if any(g is None for g in gts) or pose is None:
                if final or self.latest_ns - stamp > self.GT_WAIT_NS:
                    self.pending.popleft()
                    self.unmatched += 1
                    continue
                return
            self.pending.popleft()
            self._score(views, Ts, frame, gts, pose)

    def finish(self):
        self._resolve(final=True)

    def _score(self, views, Ts, frame, gts, pose_msg):
        import msg_adapters
        from magp_ros.engine.geometry import backproject
        from magp_ros.engine.metrics import depth_metrics, point_metrics
        gt_T = {}
        for name, p in zip(self.gt_order, pose_msg.poses):
            gt_T[name] = msg_adapters.pose_to_matrix(p)
        if any(v[0] not in gt_T for v in views):
            self.unmatched += 1  # gt/poses shorter than gt_cameras says
            return
        preds, gtd, P, Pg, C = [], [], [], [], []
        per_cam = {}
        same_frame = frame.lstrip('/') == pose_msg.header.frame_id.lstrip('/')
        T0_inv = np.linalg.inv(gt_T[views[0][0]])
        for (name, _, d, K, K_gt), T, g in zip(views, Ts, gts):
            dg = msg_adapters.depth_to_metres(g)
            if dg.shape != d.shape:
                import cv2
                d = cv2.resize(d, (dg.shape[1], dg.shape[0]), interpolation=cv2.INTER_NEAREST)
                K = None
            preds.append(d)
            gtd.append(dg)
            per_cam[name] = depth_metrics(d, dg)
            if K is None or K_gt is None:
                continue
            Tg = gt_T[name]
            if not same_frame:
                Tg = T0_inv @ Tg  # no known pose: outputs are in camera 0's frame
            P.append(backproject(np.nan_to_num(d, nan=0.0), K, T, np.float64))
            P[-1][~(np.isfinite(d) & (d > 0))] = np.nan
            Pg.append(backproject(dg, K_gt, Tg, np.float64))
            C.append(np.broadcast_to(Tg[:3, 3], dg.shape + (3,)))
        rec = {'stamp_ns': views[0][1], 'depth': depth_metrics(np.stack(preds), np.stack(gtd)),
               'per_camera': per_cam}
        if P:
            mask = np.isfinite(np.stack(gtd)[:len(P)]) & (np.stack(gtd)[:len(P)] > 0)
            rec['points'] = point_metrics(np.stack(P), np.stack(Pg), np.stack(C), mask=mask)
        self.records.append(rec)

    def summary(self):
        def mean(recs, key, sub=None):
            vals = defaultdict(list)
            for r in recs:
                m = r.get(key) if sub is None else r['per_camera'].get(sub)
                if not m:
                    continue
                for k, v in m.items():
                    if k != 'n' and v is not None and math.isfinite(v):
                        vals[k].append(v)
                vals['n'].append(m.get('n', 0))
            if not vals:
                return None
            out = {k: float(np.mean(v)) for k, v in vals.items() if k != 'n'}
            out['pixels'] = int(np.sum(vals['n']))
            return out
        return {
            'sets_evaluated': len(self.records),
            'sets_without_ground_truth': self.unmatched,
            'depth': mean(self.records, 'depth'),
            'points': mean(self.records, 'points'),
            'per_camera': {c: mean(self.records, None, c) for c in self.cameras},
        }


def metrics_markdown(summary):
    rows = [('depth', summary['depth']), ('points', summary['points'])]
    rows += [(f'depth, {c}', m) for c, m in summary['per_camera'].items()]
    lines = ['| metric | Abs (m) | AbsRel | δ<1.03 | δ<1.25 |', '|---|---|---|---|---|']
    for name, m in rows:
        if m:
            lines.append(f'| {name} | {m["abs"]:.4f} | {m["absrel"]:.4f} | {m["d1.03"]:.3f} | '
                         f'{m["d1.25"]:.3f} |')
        else:
            lines.append(f'| {name} | - | - | - | - |')
    return '\n'.join(lines)
