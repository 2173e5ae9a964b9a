"""A simulated camera looking at a calibration board moved through a scripted sequence of poses.

The board (checkerboard, default 10x7 inner corners of 25 mm as in the thesis, or
ChArUco) is rendered through a known K + plumb_bob distortion, with a little optical
blur and sensor noise, as an operator would show it to the camera: held still at a
pose, then moved to the next one (frames in between are in motion). It is both a
``FrameSource`` (``SimBoardCamera``) and, for the server, a ``Rig`` that only has a
camera (``SimBoardRig``).

World frame here is the board's object frame (``BoardSpec.object_points``: origin at
the first inner corner, x along columns, y along rows, z into the board), so each
frame's ``T_world_cam_true`` is the camera's pose relative to the board.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass

import cv2
import numpy as np

from calibration_store.schema import Calibration, CameraCalibration, TagMap
from core.board import BoardSpec
from core.geometry import Pose, exp_so3, log_so3
from core.samples import Frame

log = logging.getLogger(__name__)

# Plane frame of the renderer: x right along texture columns, y up (row 0 at +y), z out of
# the printed face. Board object frame: y down the rows, z into the board.
_R_PLANE_OBJ = np.diag([1.0, -1.0, -1.0])


@dataclass(frozen=True)
class BoardTexture:
    """The printed board as an image and where it sits relative to the board's object frame.

    Attributes
    ----------
    image : numpy.ndarray (th, tw) uint8
    width_m, height_m : float
        Printed size, m (texture spans plane x in [-w/2, w/2], y in [-h/2, h/2]).
    T_obj_plane : Pose
        The renderer's plane frame in the board object frame.
    """

    image: np.ndarray
    width_m: float
    height_m: float
    T_obj_plane: Pose


def board_texture(board: BoardSpec, px_per_square: int = 48, margin_squares: float = 0.75) -> BoardTexture:
    """Render the printed board (white margin around the squares)."""
    sx, sy = board.cols + 1, board.rows + 1
    m_px = int(round(margin_squares * px_per_square))
    tw, th = sx * px_per_square + 2 * m_px, sy * px_per_square + 2 * m_px
    if board.kind == "checkerboard":
        img = np.full((th, tw), 255, np.uint8)
        for j in range(sy):
            for i in range(sx):
                if (i + j) % 2 == 0:
                    y0, x0 = m_px + j * px_per_square, m_px + i * px_per_square
                    img[y0 : y0 + px_per_square, x0 : x0 + px_per_square] = 0
    else:
        img = board.charuco_board().generateImage((tw, th), marginSize=m_px, borderBits=1)
    s = board.square_m
    w_m, h_m = tw / px_per_square * s, th / px_per_square * s
    margin_m = m_px / px_per_square * s
    # object-frame position of the texture's top-left corner: one square + margin before corner 0
    ox = oy = -(s + margin_m)
    # plane x = obj x - ox - w/2 ; plane y = h/2 + oy - obj y  (row 0 at +y)
    p_plane_obj = np.array([-ox - w_m / 2, h_m / 2 + oy, 0.0])
    T_plane_obj = Pose(_R_PLANE_OBJ, p_plane_obj)
    return BoardTexture(img, w_m, h_m, T_plane_obj.inverse())


class _RayCache:
    """Undistorted viewing rays (z = 1) of every (supersampled) pixel of one camera."""

    def __init__(self, camera: CameraCalibration, supersample: int):
        w, h = camera.image_size
        ss = supersample
        u = (np.arange(w * ss) + 0.5) / ss - 0.5
        v = (np.arange(h * ss) + 0.5) / ss - 0.5
        uu, vv = np.meshgrid(u, v)
        pts = np.stack([uu.ravel(), vv.ravel()], axis=1).reshape(-1, 1, 2).astype(np.float64)
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 60, 1e-10)
        xy = cv2.undistortPoints(pts, camera.K, camera.dist, criteria=crit).reshape(-1, 2)
        self.rays = np.concatenate([xy, np.ones((len(xy), 1))], axis=1).astype(np.float32)  # (N, 3)
        self.shape = (h * ss, w * ss)


def _render_direct(camera: CameraCalibration, rays: _RayCache, T_cam_plane: Pose, tex: BoardTexture,
                   background: int) -> np.ndarray:
    """Ray-cast the textured plane (bilinear texture lookup), at the ray cache's resolution.

    The plane -> normalised-image map is the homography ``[r1 r2 t]``; its inverse, followed
    by plane metres -> texels, sends every pixel's undistorted ray to the texture.
    """
    th, tw = tex.image.shape
    H_cam_plane = np.column_stack([T_cam_plane.R[:, 0], T_cam_plane.R[:, 1], T_cam_plane.t])
    A_tex_plane = np.array([[tw / tex.width_m, 0.0, tw / 2 - 0.5],
                            [0.0, -th / tex.height_m, th / 2 - 0.5], [0.0, 0.0, 1.0]])
    M = (A_tex_plane @ np.linalg.inv(H_cam_plane)).astype(np.float32)
    q = rays.rays @ M.T
    w = q[:, 2]
    behind = w <= 1e-9  # the ray meets the plane behind the camera (or never)
    w[behind] = 1.0
    col, row = q[:, 0] / w, q[:, 1] / w
    col[behind] = -10
    row[behind] = -10
    return cv2.remap(tex.image, col.reshape(rays.shape), row.reshape(rays.shape), cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_CONSTANT, borderValue=int(background))


def _render_planes_fn():
    try:
        from drivers.sim.render import TexturedPlane, render_planes
    except ImportError:
        return None
    return render_planes, TexturedPlane


@dataclass(frozen=True)
class ScriptStep:
    """Hold the board at ``T_cam_obj`` for ``hold`` frames after ``move`` frames of motion to it."""

    T_cam_obj: Pose
    hold: int = 8
    move: int = 6
    label: str = ""


def pose_looking_at(board: BoardSpec, camera: CameraCalibration, u: float, v: float, distance_m: float,
                    tilt_x_deg: float = 0.0, tilt_y_deg: float = 0.0, roll_deg: float = 0.0) -> Pose:
    """``T_cam_obj`` putting the board's centre on pixel (u, v) (undistorted) at ``distance_m``.

    The board faces the camera, then turns by ``tilt_x_deg`` about its x axis, ``tilt_y_deg``
    about its y axis and ``roll_deg`` about the optical axis.
    """
    R = (exp_so3(np.array([0.0, 0.0, math.radians(roll_deg)]))
         @ exp_so3(np.array([math.radians(tilt_x_deg), 0.0, 0.0]))
         @ exp_so3(np.array([0.0, math.radians(tilt_y_deg), 0.0])))
    c_obj = np.array([(board.cols - 1) * board.square_m / 2, (board.rows - 1) * board.square_m / 2, 0.0])
    ray = np.linalg.solve(camera.K, np.array([u, v, 1.0]))
    t = distance_m * ray / ray[2] - R @ c_obj
    return Pose(R, t)


def board_outline_px(board: BoardSpec, camera: CameraCalibration, T_cam_obj: Pose) -> np.ndarray:
    """(N, 2) distorted pixel positions of the board's corners and its squares' outer edge."""
    s = board.square_m
    x0, y0, x1, y1 = -s, -s, board.cols * s, board.rows * s
    edge = []
    for a in np.linspace(0, 1, 9):
        edge += [[x0 + a * (x1 - x0), y0, 0], [x0 + a * (x1 - x0), y1, 0],
                 [x0, y0 + a * (y1 - y0), 0], [x1, y0 + a * (y1 - y0), 0]]
    pts = np.vstack([board.object_points(), np.array(edge)]).astype(np.float64)
    rvec, _ = cv2.Rodrigues(T_cam_obj.R)
    px, _ = cv2.projectPoints(pts, rvec, T_cam_obj.t, camera.K, camera.dist)
    return px.reshape(-1, 2)


def fits_in_image(board: BoardSpec, camera: CameraCalibration, T_cam_obj: Pose,
                  margin_px: float = 12) -> bool:
    """The whole board (corners and outer edge) is inside the image with ``margin_px`` to spare."""
    w, h = camera.image_size
    pts_cam = T_cam_obj.apply(board.object_points().astype(float))
    if np.any(pts_cam[:, 2] <= 0.05):
        return False
    px = board_outline_px(board, camera, T_cam_obj)
    return bool(np.all((px[:, 0] >= margin_px) & (px[:, 0] <= w - 1 - margin_px)
                       & (px[:, 1] >= margin_px) & (px[:, 1] <= h - 1 - margin_px)))


def _fit(board: BoardSpec, camera: CameraCalibration, u: float, v: float, d: float, tx: float, ty: float,
         roll: float) -> Pose | None:
    """The pose at (u, v), backed off from distance ``d`` until the whole board is in view."""
    for k in range(40):
        dd = d * (1.06 ** k)
        T = pose_looking_at(board, camera, u, v, dd, tx, ty, roll)
        if fits_in_image(board, camera, T):
            return T
        # pull the centre a little towards the image centre while backing off
        w, h = camera.image_size
        u = u + 0.05 * (w / 2 - u)
        v = v + 0.05 * (h / 2 - v)
    return None


def operator_script(board: BoardSpec, camera: CameraCalibration, *, seed: int = 0, hold: int = 8,
                    move: int = 6) -> list[ScriptStep]:
    """A calibration session as a careful operator would do it.

    The board visits the image centre and edges, all four image corners, is tilted about
    40 degrees each way, brought close to fill the image and shown from further away.
    Poses are backed off until the whole board is in view, except for a ChArUco board's
    extra close-ups, which show only part of it.
    """
    rng = np.random.default_rng(seed)
    w, h = camera.image_size
    fx = camera.fx
    span = max(board.cols + 1, board.rows + 1) * board.square_m
    d_fill = fx * span / (0.8 * w)  # distance where the board fills ~80% of the width
    plan = [  # (u frac, v frac, distance x d_fill, tilt_x, tilt_y, roll, label)
        (0.5, 0.5, 1.6, 0, 0, 0, "centre"),
        (0.1, 0.1, 2.2, 10, -10, 5, "top-left"), (0.9, 0.1, 2.2, 10, 10, -5, "top-right"),
        (0.9, 0.9, 2.2, -10, 10, 5, "bottom-right"), (0.1, 0.9, 2.2, -10, -10, -5, "bottom-left"),
        (0.5, 0.1, 2.0, 15, 0, 0, "top"), (0.5, 0.9, 2.0, -15, 0, 0, "bottom"),
        (0.1, 0.5, 2.0, 0, -15, 0, "left"), (0.9, 0.5, 2.0, 0, 15, 0, "right"),
        (0.5, 0.5, 1.5, 40, 0, 0, "tilt up"), (0.5, 0.5, 1.5, -40, 0, 0, "tilt down"),
        (0.5, 0.5, 1.5, 0, 40, 0, "tilt right"), (0.5, 0.5, 1.5, 0, -40, 0, "tilt left"),
        (0.3, 0.35, 1.7, 30, 30, 10, "tilt diagonal"), (0.7, 0.65, 1.7, -30, -30, -10, "tilt diagonal 2"),
        (0.5, 0.5, 1.0, 0, 0, 0, "close-up"), (0.5, 0.5, 1.05, 20, -15, 0, "close-up tilted"),
        (0.45, 0.5, 1.05, -15, 20, 3, "close-up tilted 2"),
        (0.25, 0.3, 2.8, 0, 25, 0, "far top-left"), (0.75, 0.7, 2.8, 25, 0, 0, "far bottom-right"),
        (0.15, 0.75, 2.4, -20, 30, 8, "bottom-left tilted"),
        (0.85, 0.25, 2.4, 20, -30, -8, "top-right tilted"),
    ]
    if board.kind == "charuco":  # partial views count: also go closer than the whole board allows
        plan += [(0.5, 0.5, 0.7, 0, 0, 0, "close-up partial"),
                 (0.4, 0.55, 0.75, 15, 20, 0, "close-up partial 2")]
    steps = []
    for fu, fv, dk, tx, ty, roll, label in plan:
        j = rng.normal(0, 2.0, 3)  # a human never hits the same angle twice
        if "partial" in label:
            T = pose_looking_at(board, camera, fu * w, fv * h, dk * d_fill, tx + j[0], ty + j[1], roll + j[2])
            steps.append(ScriptStep(T, hold=hold, move=move, label=label))
            continue
        T = _fit(board, camera, fu * w, fv * h, dk * d_fill, tx + j[0], ty + j[1], roll + j[2])
        if T is None:
            log.debug("script pose %s does not fit; skipped", label)
            continue
        steps.append(ScriptStep(T, hold=hold, move=move, label=label))
    return steps


def _interpolate(a: Pose, b: Pose, f: float) -> Pose:
    """The pose a fraction ``f`` of the way from ``a`` to ``b`` (geodesic rotation, linear translation)."""
    dR = exp_so3(f * log_so3(a.R.T @ b.R))
    return Pose(a.R @ dR, (1 - f) * a.t + f * b.t)


class SimBoardCamera:
    """A ``FrameSource`` rendering a board in a scripted sequence of poses.

    Parameters
    ----------
    board : BoardSpec
        Default: the thesis's 10x7 checkerboard, 25 mm.
    camera : CameraCalibration
        The simulated camera's true intrinsics (default: ``CameraCalibration()``, the thesis's K
        with a wide-angle distortion).
    script : list of ScriptStep or None
        Default ``operator_script(board, camera, seed=seed)``.
    fps : float
        Frame rate, Hz; frames are paced in real time when ``realtime``.
    loop : bool
        Start the script again at its end (else ``read`` returns None once done).
    noise_std : float
        Sensor noise, grey levels (seeded).
    blur_sigma : float
        Optical blur, px.
    supersample : int
        Rendering supersampling per axis (anti-aliasing) of the built-in renderer.
    renderer : str
        ``"auto"``: ``drivers.sim.render.render_planes`` when importable (falling back to the
        built-in ray caster, with a logged error, if it fails); ``"builtin"``; ``"external"``.
    """

    def __init__(self, board: BoardSpec | None = None, camera: CameraCalibration | None = None, *,
                 script: list[ScriptStep] | None = None, fps: float = 30.0, realtime: bool = True,
                 loop: bool = False, seed: int = 0, noise_std: float = 2.0, blur_sigma: float = 0.6,
                 supersample: int = 2, background: int = 110, renderer: str = "auto"):
        self.board = board or BoardSpec()
        self.camera = camera or CameraCalibration()
        self.script = script if script is not None else operator_script(self.board, self.camera, seed=seed)
        if not self.script:
            raise ValueError("the board script is empty (no pose fits in the image)")
        self.fps, self.realtime, self.loop = fps, realtime, loop
        self.noise_std, self.blur_sigma, self.background = noise_std, blur_sigma, background
        self._rng = np.random.default_rng(seed)
        self._tex = board_texture(self.board)
        self._ss = supersample
        self._rays: _RayCache | None = None
        if renderer not in ("auto", "builtin", "external"):
            raise ValueError(f"renderer must be auto, builtin or external, got {renderer!r}")
        self._external = None if renderer == "builtin" else _render_planes_fn()
        if renderer == "external" and self._external is None:
            raise ImportError("drivers.sim.render is not available")
        self._strict = renderer == "external"
        self._poses = self._expand()
        self._i = 0
        self._seq = 0
        self._t0 = time.monotonic_ns()
        self._next = time.monotonic()
        self._closed = False
        self._lock = threading.Lock()

    def _expand(self) -> list[Pose]:
        poses: list[Pose] = []
        prev = None
        for step in self.script:
            if prev is not None:
                for k in range(1, step.move + 1):
                    poses.append(_interpolate(prev, step.T_cam_obj, k / (step.move + 1)))
            poses += [step.T_cam_obj] * step.hold
            prev = step.T_cam_obj
        return poses

    @property
    def n_frames(self) -> int:
        """Frames in one pass of the script."""
        return len(self._poses)

    def render(self, T_cam_obj: Pose) -> np.ndarray:
        """One (H, W) uint8 image of the board at ``T_cam_obj`` (with blur and noise)."""
        T_cam_plane = T_cam_obj @ self._tex.T_obj_plane
        img = None
        if self._external is not None:
            try:
                img = self._render_external(T_cam_obj)
            except Exception:  # noqa: BLE001 - degrade to the built-in renderer, say so once
                if self._strict:
                    raise
                log.exception("drivers.sim.render failed; using the built-in board renderer")
                self._external = None
        if img is None:
            if self._rays is None:
                self._rays = _RayCache(self.camera, self._ss)
            big = _render_direct(self.camera, self._rays, T_cam_plane, self._tex, self.background)
            w, h = self.camera.image_size
            img = cv2.resize(big, (w, h), interpolation=cv2.INTER_AREA).astype(np.float32)
        if self.blur_sigma > 0:
            img = cv2.GaussianBlur(img, (0, 0), self.blur_sigma)
        if self.noise_std > 0:
            img += self._rng.normal(0.0, self.noise_std, img.shape).astype(np.float32)
        return np.clip(img + 0.5, 0, 255).astype(np.uint8)

    def _render_external(self, T_cam_obj: Pose) -> np.ndarray:
        render_planes, TexturedPlane = self._external
        T_world_cam = T_cam_obj.inverse()  # world = board object frame
        tex = self._tex
        plane = TexturedPlane(tex.image, tex.T_obj_plane, tex.width_m, tex.height_m)
        img = render_planes(self.camera, T_world_cam, [plane], background=self.background, water=None,
                            rng=None)
        if img.ndim == 3:
            img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        return img.astype(np.float32)

    def read(self, timeout: float | None = None) -> Frame | None:
        """The next frame of the script (paced at ``fps`` when realtime); None when it is over."""
        with self._lock:
            if self._closed:
                return None
            if self._i >= len(self._poses):
                if not self.loop:
                    return None
                self._i = 0
            if self.realtime:
                delay = self._next - time.monotonic()
                if timeout is not None and delay > timeout:
                    time.sleep(max(0.0, timeout))
                    return None
                if delay > 0:
                    time.sleep(delay)
                self._next = max(self._next + 1.0 / self.fps, time.monotonic() - 1.0 / self.fps)
            T_cam_obj = self._poses[self._i]
            self._i += 1
            seq = self._seq
            self._seq += 1
        image = self.render(T_cam_obj)
        t_ns = time.monotonic_ns() if self.realtime else self._t0 + int(seq * 1e9 / self.fps)
        return Frame(t_ns=t_ns, image=image, seq=seq, T_world_cam_true=T_cam_obj.inverse())

    def status(self) -> dict:
        b = self.board
        ended = self._i >= len(self._poses) and not self.loop
        return {"kind": "sim_board", "device": f"simulated {b.kind} {b.cols}x{b.rows}",
                "state": "closed" if self._closed else ("ended" if ended else "running"),
                "frames": self._seq, "script_frames": len(self._poses), "dropped": 0,
                "renderer": "drivers.sim.render" if self._external is not None else "built-in"}

    def close(self) -> None:
        self._closed = True


class SimBoardRig:
    """A ``Rig`` with only a camera: the board simulator, for serving the wizard without hardware."""

    def __init__(self, camera: SimBoardCamera, calibration: Calibration | None = None,
                 tagmap: TagMap | None = None):
        self.source = camera
        self.calibration = calibration or Calibration()
        self.tagmap = tagmap or TagMap()
        self._closed = threading.Event()

    def events(self) -> Iterator[Frame]:
        while not self._closed.is_set():
            frame = self.source.read(timeout=0.5)
            if frame is None:
                if self.source.status()["state"] != "running":
                    return
                continue
            yield frame

    def status(self) -> dict:
        return {"kind": "sim_board", "camera": self.source.status()}

    def close(self) -> None:
        self._closed.set()
        self.source.close()


# Where the operator can hold the board, as fractions of the image (u, v) of its centre.
PLACES = {"centre": (0.5, 0.5), "top-left": (0.1, 0.1), "top": (0.5, 0.1), "top-right": (0.9, 0.1),
          "left": (0.1, 0.5), "right": (0.9, 0.5), "bottom-left": (0.1, 0.9), "bottom": (0.5, 0.9),
          "bottom-right": (0.9, 0.9)}
# Tilts (tilt_x, tilt_y) in degrees; "up" leans the board's top edge away from the camera.
TILTS = {"flat": (0.0, 0.0), "up": (40.0, 0.0), "down": (-40.0, 0.0), "left": (0.0, -40.0),
         "right": (0.0, 40.0)}
# Distances as multiples of the distance at which the board fills ~80 % of the image width.
DISTANCES = {"near": 1.0, "mid": 1.6, "far": 2.4}


class BoardScene:
    """A checkerboard the simulated rig's camera shows instead of its scene, moved by the operator.

    The camera wizard switches it on (``enter``) while it runs on a simulated rig; each
    ``move`` (a place in the image, a tilt and a distance, as an operator would hold the
    board) sends the board there over ``move_frames`` frames, where it then stays still,
    so the wizard sees motion, then a still view to judge. A pose that would put part of
    the board out of the image is backed off until all of it is in view.

    Parameters
    ----------
    camera : CameraCalibration
        The simulated camera's true intrinsics (the rig's), which the wizard should find.
    seed : int
        Seeds the sensor noise and the small hand jitter of each pose.
    move_frames : int
        Frames the board takes to reach a new pose.
    """

    def __init__(self, camera: CameraCalibration, *, seed: int = 0, move_frames: int = 8):
        self.camera = camera
        self.seed = int(seed)
        self.move_frames = int(move_frames)
        self._lock = threading.Lock()
        self._rng = np.random.default_rng([self.seed, 0xB0A2D])
        self._cam: SimBoardCamera | None = None
        self._board: BoardSpec | None = None
        self._from: Pose | None = None
        self._to: Pose | None = None
        self._k = 0
        self._pose_name = ""
        self._moves = 0

    @property
    def active(self) -> bool:
        return self._cam is not None

    def enter(self, board: BoardSpec | None = None) -> None:
        """Show ``board`` (default: the 10x7, 25 mm checkerboard) at the image centre."""
        board = board or BoardSpec()
        cam = SimBoardCamera(board, self.camera, script=[ScriptStep(Pose.identity())], realtime=False,
                             seed=self.seed)
        with self._lock:
            self._cam, self._board = cam, board
            self._from = self._to = None
            self._moves = 0
        self.move("centre", "flat", "mid")
        log.info("simulated board scene on: %s", board.to_dict())

    def leave(self) -> None:
        """Back to the rig's own scene."""
        with self._lock:
            was = self._cam is not None
            self._cam = None
        if was:
            log.info("simulated board scene off")

    def move(self, place: str = "centre", tilt: str = "flat", distance: str = "mid") -> dict:
        """Send the board to ``place`` (``PLACES``), tilted ``tilt`` (``TILTS``), at ``distance``
        (``DISTANCES``). Raises ValueError on an unknown name or when the scene is off."""
        if place not in PLACES:
            raise ValueError(f"place must be one of {', '.join(PLACES)}, got {place!r}")
        if tilt not in TILTS:
            raise ValueError(f"tilt must be one of {', '.join(TILTS)}, got {tilt!r}")
        if distance not in DISTANCES:
            raise ValueError(f"distance must be one of {', '.join(DISTANCES)}, got {distance!r}")
        with self._lock:
            if self._cam is None:
                raise ValueError("the simulated board is not shown (start the camera wizard first)")
            board = self._board
            w, h = self.camera.image_size
            span = max(board.cols + 1, board.rows + 1) * board.square_m
            d_fill = self.camera.fx * span / (0.8 * w)
            fu, fv = PLACES[place]
            tx, ty = TILTS[tilt]
            j = self._rng.normal(0.0, 2.0, 3)  # a hand never holds the same angle twice
            T = _fit(board, self.camera, fu * w, fv * h, DISTANCES[distance] * d_fill, tx + j[0], ty + j[1],
                     j[2])
            if T is None:
                raise ValueError(f"the board cannot be shown whole at {place}, {tilt}, {distance}")
            self._from = self._current() if self._to is not None else T
            self._to = T
            self._k = 0
            self._pose_name = f"{place}, {tilt}, {distance}"
            self._moves += 1
            return self._status_locked()

    def _current(self) -> Pose:
        if self._from is None or self._k >= self.move_frames:
            return self._to
        return _interpolate(self._from, self._to, self._k / self.move_frames)

    def next_image(self) -> np.ndarray | None:
        """The next frame of the board (advancing its motion by one frame); None when off."""
        with self._lock:
            cam = self._cam
            if cam is None or self._to is None:
                return None
            self._k = min(self._k + 1, self.move_frames)
            T = self._current()
        return cam.render(T)

    def _status_locked(self) -> dict:
        board = None if self._board is None else self._board.to_dict()
        return {"active": self._cam is not None, "board": board,
                "pose": self._pose_name, "moving": self._k < self.move_frames, "moves": self._moves,
                "places": list(PLACES), "tilts": list(TILTS), "distances": list(DISTANCES)}

    def status(self) -> dict:
        with self._lock:
            return self._status_locked()
