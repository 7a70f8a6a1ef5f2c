"""Object pose tracking on depth images with FoundationPose's interface: `register(K, rgb, depth, mask) -> 4x4`,
then `track(rgb, depth) -> 4x4`, so that a real FoundationPose server can be plugged in later. Works on the images
of a calibrated camera, the sim's or a real one (funcanon.robot.scene); knows nothing of either.

`DepthTracker` registers the object's mesh to the points of a depth image: FPFH features and RANSAC for the
first pose (inside the segmentation mask; also tried upright at every 30 degrees of heading, and the pose that
explains most of the points seen taken), then ICP seeded with the previous pose (or a guess) near where it was,
less the table top and any pixels it is told to ignore (the robot's own); a poor fit is not believed.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation


class PoseTracker(Protocol):
    def register(self, K: np.ndarray, rgb: np.ndarray, depth: np.ndarray, mask: np.ndarray) -> np.ndarray: ...

    def track(self, rgb: np.ndarray, depth: np.ndarray) -> np.ndarray: ...


def backproject(K: np.ndarray, depth: np.ndarray, cam_to_world: np.ndarray, mask: np.ndarray | None = None,
                max_depth: float = 3.0) -> np.ndarray:
    """World points (N x 3) of the valid depth pixels (OpenCV camera convention), optionally inside `mask`."""
    v, u = np.nonzero((depth < max_depth) & (mask if mask is not None else True))
    z = depth[v, u]
    cam = np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], axis=1)
    return cam @ cam_to_world[:3, :3].T + cam_to_world[:3, 3]


def sphere_window(K: np.ndarray, cam_to_world: np.ndarray, centre: np.ndarray, radius: float,
                  shape: tuple[int, ...]) -> tuple[slice, slice]:
    """The rows and columns of the image (of `shape`) within which every image of a sphere (world frame) lies:
    only those pixels need back-projecting to find its points (a 640 x 480 image has 307,200, a kettle's window a
    tenth of them). The whole image where the sphere reaches the camera's plane."""
    c = np.linalg.inv(cam_to_world) @ np.r_[centre, 1.0]
    if c[2] - radius <= 1e-3:
        return slice(0, shape[0]), slice(0, shape[1])
    # a point of the sphere (centre c, radius r) has x / z within r |c| / (z (z - r)) of the centre's x / z
    half = np.array([K[0, 0], K[1, 1]]) * radius * np.linalg.norm(c[:3]) / (c[2] * (c[2] - radius))
    u, v = K[0, 0] * c[0] / c[2] + K[0, 2], K[1, 1] * c[1] / c[2] + K[1, 2]
    lo = np.floor([u - half[0], v - half[1]]).astype(int)
    hi = np.ceil([u + half[0], v + half[1]]).astype(int) + 1
    return slice(int(np.clip(lo[1], 0, shape[0])), int(np.clip(hi[1], 0, shape[0]))), \
        slice(int(np.clip(lo[0], 0, shape[1])), int(np.clip(hi[0], 0, shape[1])))


def pose_error(estimate: np.ndarray, truth: np.ndarray, symmetric: bool = False) -> tuple[float, float]:
    """Translation error (m) and rotation error (deg) between two 4x4 poses; for an object symmetric about its
    z axis only the tilt of that axis counts (any turn about it looks the same)."""
    if symmetric:
        cos = float(np.clip(estimate[:3, 2] @ truth[:3, 2], -1.0, 1.0))
        dr = float(np.arccos(cos))
    else:
        dr = float(Rotation.from_matrix(estimate[:3, :3] @ truth[:3, :3].T).magnitude())
    return float(np.linalg.norm(estimate[:3, 3] - truth[:3, 3])), float(np.degrees(dr))


class DepthTracker:
    """Pose of a known mesh from depth images of a calibrated camera (`cam_to_world`, OpenCV convention)."""

    def __init__(self, mesh: trimesh.Trimesh, cam_to_world: np.ndarray, voxel: float = 0.004, seed: int = 0,
                 floor_z: float | None = None, yaw_step_deg: float | None = 30.0) -> None:
        import open3d as o3d

        self.o3d = o3d
        o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
        self.cam_to_world = np.asarray(cam_to_world, dtype=float)
        self.voxel = voxel
        self.seed = seed
        pts = trimesh.sample.sample_surface_even(mesh, 3000, seed=seed)[0]
        self.model = self._cloud(pts)
        self.radius = float(np.linalg.norm(mesh.extents) / 2)
        self.centre = np.asarray(mesh.bounds.mean(axis=0), dtype=float)
        self.tie = 0.03  # fitness within this of the best: as good a fit (then the upright pose is taken)
        # the headings the first pose is also looked for at, upright (None: global registration's pose alone)
        self.yaw_step = None if yaw_step_deg is None else float(np.radians(yaw_step_deg))
        self.explained_tie = 0.01  # share of the points seen explained within this of the best: as good
        self.floor_z = floor_z  # the table top (world z), whose points tracking leaves out: a lifted object's fit
        # otherwise stays on the table where it stood
        self.min_fitness = 0.2  # share of model points matched below which a tracking fit is not believed
        self.lost = False  # whether the last track() kept the pose before it (too few points, or a bad fit)
        self.K: np.ndarray | None = None
        self.last: np.ndarray | None = None
        self.hand_at: np.ndarray | None = None  # the hand's pose at the last `follow`

    def _cloud(self, points: np.ndarray) -> Any:
        o3d = self.o3d
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=float)))
        pcd = pcd.voxel_down_sample(self.voxel)
        pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=3 * self.voxel, max_nn=30))
        return pcd

    def _fpfh(self, pcd: Any) -> Any:
        reg = self.o3d.pipelines.registration
        return reg.compute_fpfh_feature(pcd, self.o3d.geometry.KDTreeSearchParamHybrid(radius=6 * self.voxel,
                                                                                      max_nn=100))

    def _icp_scored(self, scene: Any, init: np.ndarray) -> tuple[np.ndarray, float]:
        """ICP from `init`, coarse then fine; the pose and its fitness (share of model points matched)."""
        reg = self.o3d.pipelines.registration
        result = None
        for dist in (4 * self.voxel, 1.5 * self.voxel):
            result = reg.registration_icp(self.model, scene, dist, init, reg.TransformationEstimationPointToPlane())
            init = result.transformation
        assert result is not None
        return np.asarray(init), float(result.fitness)

    def _flipped(self, pose: np.ndarray) -> np.ndarray:
        """The pose turned upside down about the model's centre (a half turn about its x axis)."""
        flip = np.eye(4)
        flip[:3, :3] = np.diag([1.0, -1.0, -1.0])
        flip[:3, 3] = self.centre - flip[:3, :3] @ self.centre
        return pose @ flip

    def register(self, K: np.ndarray, rgb: np.ndarray | None, depth: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """The first pose: ICP of the mesh to the masked points from global registration's pose (FPFH + RANSAC), from
        it upside down, and from the mesh upright at every `yaw_step`; the pose that explains the points best."""
        o3d, reg = self.o3d, self.o3d.pipelines.registration
        self.K = np.asarray(K, dtype=float)
        points = backproject(self.K, depth, self.cam_to_world, mask.astype(bool))
        if len(points) < 30:
            raise ValueError(f"the object shows only {len(points)} depth points: too few to register")
        scene = self._cloud(points)
        o3d.utility.random.seed(self.seed)
        best = None
        for _ in range(2):  # RANSAC is randomised: keep the better of two tries
            result = reg.registration_ransac_based_on_feature_matching(
                self.model, scene, self._fpfh(self.model), self._fpfh(scene), True, 2 * self.voxel,
                reg.TransformationEstimationPointToPoint(False), 3,
                [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9),
                 reg.CorrespondenceCheckerBasedOnDistance(2 * self.voxel)],
                reg.RANSACConvergenceCriteria(100000, 0.999))
            if best is None or result.fitness > best.fitness:
                best = result
        assert best is not None
        # RANSAC's pose, the same upside down (a top-bottom symmetric shape, a can, fits as well either way), and
        # the mesh standing upright over the points at every `yaw_step` of heading (an object stands on a table,
        # and from one view RANSAC often takes a handle's or a spout's side for the other)
        found = np.asarray(best.transformation)
        inits = [found, self._flipped(found), *self._upright(points)]
        candidates = [(pose, self._explained(scene, pose), f)
                      for pose, f in (self._icp_scored(scene, init) for init in inits)]
        # the poses that explain most of the points seen (a pose that leaves a handle's points unexplained is the
        # wrong one; hidden parts of the mesh do not count against it), of those the best fits, and of those the
        # most upright
        top = max(c for _, c, _ in candidates)
        good = [(pose, f) for pose, c, f in candidates if c >= top - self.explained_tie]
        fit = max(f for _, f in good)
        self.last = max((pose for pose, f in good if f >= fit - self.tie), key=lambda pose: pose[2, 2])
        return self.last.copy()

    def _upright(self, points: np.ndarray) -> list[np.ndarray]:
        """The mesh upright, its centre over the points' centroid and at their height, at every `yaw_step`."""
        out: list[np.ndarray] = []
        if self.yaw_step is None:
            return out
        for yaw in np.arange(0.0, 2 * np.pi, self.yaw_step):
            pose = np.eye(4)
            pose[:3, :3] = Rotation.from_euler("z", yaw).as_matrix()
            pose[:3, 3] = points.mean(axis=0) - pose[:3, :3] @ self.centre
            out.append(pose)
        return out

    def _explained(self, scene: Any, pose: np.ndarray) -> float:
        """The share of the scene's points within ICP's fine distance of the mesh at `pose`."""
        reg = self.o3d.pipelines.registration
        return float(reg.evaluate_registration(scene, self.model, 1.5 * self.voxel, np.linalg.inv(pose)).fitness)

    def start(self, K: np.ndarray, pose: np.ndarray) -> np.ndarray:
        """Tracking from a known first pose instead of a global registration: one measured by hand, a fiducial's or
        a detector's (no segmentation mask needed); the first `track` refines it by ICP."""
        pose = np.asarray(pose, dtype=float)
        if pose.shape != (4, 4) or not np.isfinite(pose).all():
            raise ValueError("a first pose must be a finite 4 x 4 transform")
        self.K, self.last, self.lost, self.hand_at = np.asarray(K, dtype=float), pose.copy(), False, None
        return pose.copy()

    def follow(self, rgb: np.ndarray | None, depth: np.ndarray, hand: np.ndarray, held: bool,
               ignore: np.ndarray | None = None) -> np.ndarray:
        """`track`, the hand at `hand` (4 x 4): an object the hand holds is looked for where the hand's motion since
        the last call took it (a lifted object moves further between frames than ICP reaches on its own)."""
        guess = None
        if held and self.hand_at is not None and self.last is not None:
            guess = hand @ np.linalg.inv(self.hand_at) @ self.last
        self.hand_at = np.asarray(hand, dtype=float).copy()
        return self.track(rgb, depth, guess, ignore)

    def track(self, rgb: np.ndarray | None, depth: np.ndarray, guess: np.ndarray | None = None,
              ignore: np.ndarray | None = None) -> np.ndarray:
        """The next pose: ICP from `guess` (where the object is expected, e.g. moved with the hand that holds it)
        or else the previous pose, on the depth points near there, less the pixels in `ignore` (the robot's own,
        known from its model and joint states: the fingers round a held object pull the fit to them). A fit that
        matches little of the model, or leaps further than the object's size, is ICP running off on a few points
        (it ran off by metres): the starting pose stands then, and `lost` says so."""
        if self.last is None or self.K is None:
            raise RuntimeError("call register() or start() before track()")
        start = self.last if guess is None else np.asarray(guess, dtype=float)
        rows, cols = sphere_window(self.K, self.cam_to_world, start[:3, 3], 1.5 * self.radius, depth.shape)
        K = self.K.copy()  # the window's own intrinsics: its corner is the principal point's origin
        K[0, 2], K[1, 2] = K[0, 2] - cols.start, K[1, 2] - rows.start
        points = backproject(K, depth[rows, cols], self.cam_to_world, None if ignore is None else ~ignore[rows, cols])
        near = np.linalg.norm(points - start[:3, 3], axis=1) < 1.5 * self.radius
        if self.floor_z is not None:
            near &= points[:, 2] > self.floor_z + self.voxel
        self.last, self.lost = start.copy(), True
        if near.sum() >= 30:
            pose, fitness = self._icp_scored(self._cloud(points[near]), start)
            if fitness >= self.min_fitness and np.linalg.norm(pose[:3, 3] - start[:3, 3]) <= self.radius:
                self.last, self.lost = pose, False
        return self.last.copy()
