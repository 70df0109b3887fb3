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
    `magp_ros.training.eval` (per set, pooling the pixels of all views; then the mean over sets).

    Scores what the bag has: depth for the cameras with ``<camera>/gt/depth``, poses (each
    camera relative to the first) where ``gt/poses`` covers every camera, points where a
    camera has both. ``scored`` says which were scored, ``skipped`` why the others were not.
    """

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
        self.depth_cameras = [c for c in self.cameras if c in self.depth_topics.values()]
        self.use_poses = self.poses_topic is not None and not unknown
        self.skipped = {}
        if not self.depth_cameras:
            self.skipped['depth'] = 'no <camera>/gt/depth in the bag'
        elif len(self.depth_cameras) < len(self.cameras):
            self.skipped['depth of ' + ', '.join(
                c for c in self.cameras if c not in self.depth_cameras)] = 'no gt/depth'
        if not self.use_poses:
            self.skipped['poses'] = ('no gt/poses in the bag' if self.poses_topic is None
                                     else f'gt/poses has no entries for {unknown}')
        elif len(self.cameras) < 2:
            self.skipped['poses'] = 'one camera: no pose relative to another to score'
        if not (self.depth_cameras and self.use_poses):
            self.skipped['points'] = 'needs both <camera>/gt/depth and gt/poses'
        self.scored = {'depth': list(self.depth_cameras),
                       'poses': self.use_poses and len(self.cameras) > 1,
                       'points': bool(self.depth_cameras and self.use_poses)}
        self.gt_depth = {cam: deque(maxlen=64) for cam in self.cameras}  # (stamp, msg)
        self.gt_poses = deque(maxlen=64)
        self.pending = deque()
        self.scale_reliable = defaultdict(lambda: [0, 0])   # camera -> [sets reliable, sets]
        self.records = []
        self.unmatched = 0
        self.latest_ns = 0

    @property
    def usable(self):
        """Anything at all to score."""
        return bool(self.scored['depth'] or self.scored['poses'])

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
        for cam, ok in getattr(result, 'scale_reliable', {}).items():
            self.scale_reliable[cam][0] += int(ok)
            self.scale_reliable[cam][1] += 1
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
            gts = [self._nearest(self.gt_depth[name], s, slop)
                   if name in self.depth_cameras else False for name, s, *_ in views]
            pose = self._nearest(self.gt_poses, stamp, slop) if self.use_poses else False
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
        """gts: per view its gt depth message, False where the camera has none; pose_msg:
        the gt PoseArray, False when poses are not scored."""
        import msg_adapters
        from magp_ros.engine.geometry import backproject
        from magp_ros.engine.metrics import depth_metrics, point_metrics, relative_pose_errors
        gt_T = {}
        if pose_msg is not False:
            for name, p in zip(self.gt_order, pose_msg.poses):
                gt_T[name] = msg_adapters.pose_to_matrix(p)
            if any(v[0] not in gt_T for v in views):
                self.unmatched += 1  # gt/poses shorter than gt_cameras says
                return
        preds, gtd, P, Pg, C, pm = [], [], [], [], [], []
        per_cam = {}
        rec = {'stamp_ns': views[0][1]}
        if gt_T and len(views) > 1:
            Tp = [np.asarray(T, np.float64) for T in Ts]
            Tg = [gt_T[v[0]] for v in views]
            errs = [relative_pose_errors(Tp, Tg, 0, j) for j in range(1, len(views))]
            rec['poses'] = {'rot_deg': float(np.mean([e[0] for e in errs])),
                            'trans_m': float(np.mean([e[1] for e in errs])),
                            'n': len(errs)}
        same_frame = pose_msg is not False and \
            frame.lstrip('/') == pose_msg.header.frame_id.lstrip('/')
        T0_inv = np.linalg.inv(gt_T[views[0][0]]) if gt_T else None
        for (name, _, d, K, K_gt), T, g in zip(views, Ts, gts):
            if g is False:
                continue
            dg = msg_adapters.depth_to_metres(g)
            if dg.shape != d.shape:
                import cv2
                d = cv2.resize(d, (dg.shape[1], dg.shape[0]), interpolation=cv2.INTER_NEAREST)
                K = None
            preds.append(d)
            gtd.append(dg)
            per_cam[name] = depth_metrics(d, dg)
            if K is None or K_gt is None or not gt_T:
                continue
            Tg = gt_T[name]
            if not same_frame:
                Tg = T0_inv @ Tg  # no known pose: outputs are in camera 0's frame
            P.append(backproject(np.nan_to_num(d, nan=0.0), K, T, np.float64))
            P[-1][~(np.isfinite(d) & (d > 0))] = np.nan
            Pg.append(backproject(dg, K_gt, Tg, np.float64))
            C.append(np.broadcast_to(Tg[:3, 3], dg.shape + (3,)))
            pm.append(np.isfinite(dg) & (dg > 0))
        rec['per_camera'] = per_cam
        if preds:
            rec['depth'] = depth_metrics(np.stack(preds), np.stack(gtd))
        if P:
            rec['points'] = point_metrics(np.stack(P), np.stack(Pg), np.stack(C),
                                          mask=np.stack(pm))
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
            'scored': dict(self.scored),
            'skipped': dict(self.skipped),
            'depth': mean(self.records, 'depth'),
            'points': mean(self.records, 'points'),
            'poses': _mean_poses(self.records),
            'per_camera': {c: mean(self.records, None, c) for c in self.depth_cameras},
            # per camera, the share of processed sets whose metric scale was reliable
            'scale_reliable': {c: ok / n for c, (ok, n) in self.scale_reliable.items() if n},
        }


def _mean_poses(records):
    recs = [r['poses'] for r in records if r.get('poses')]
    if not recs:
        return None
    return {'rot_deg': float(np.mean([r['rot_deg'] for r in recs])),
            'trans_m': float(np.mean([r['trans_m'] for r in recs])),
            'pairs': int(sum(r['n'] for r in recs))}


def metrics_markdown(summary):
    skipped = summary.get('skipped', {})
    rows = [(k, summary[k]) for k in ('depth', 'points') if k not in skipped]
    rows += [(f'depth, {c}', m) for c, m in summary['per_camera'].items()]
    lines = ['| metric | Abs (m) | AbsRel | δ<1.03 | δ<1.25 |', '|---|---|---|---|---|']
    for name, m in rows:
        if m:
            lines.append(f'| {name} | {m["abs"]:.4f} | {m["absrel"]:.4f} | {m["d1.03"]:.3f} | '
                         f'{m["d1.25"]:.3f} |')
        else:
            lines.append(f'| {name} | - | - | - | - |')
    p = summary.get('poses')
    if p:
        lines.append('')
        lines.append(f'poses (each camera relative to the first, {p["pairs"]} pairs): rotation '
                     f'{p["rot_deg"]:.3f} deg, translation {p["trans_m"]:.4f} m')
    for what, why in skipped.items():
        lines.append(f'skipped: {what} ({why})')
    return '\n'.join(lines)
