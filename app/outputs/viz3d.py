"""The 3D view output: a viser server in this process (its own port) showing tags, camera, IMU and
trajectories.

``on_imu`` / ``on_frame`` only keep the latest poses (under a lock, at ``rate_hz``); the view's
own thread draws them, so viser never runs on the pipeline thread.
"""

from __future__ import annotations

import logging
import math
import threading
import time

import numpy as np

from app.outputs.base import OutputContext, OutputHealth
from core.geometry import Pose, rotmat_to_quat
from core.samples import Frame, ImuSample
from fusion.pipeline import FrameResult

log = logging.getLogger(__name__)

UNWATCHED_TRACK_HZ = 5.0  # fused poses kept a second for the trajectory while no browser looks
COLORS = {"fused": (30, 110, 255), "tag": (255, 140, 0), "truth": (40, 180, 60)}
# Survey review: prior (grey wireframe) and surveyed tags side by side, with 1-sigma position
# ellipsoids drawn this many times larger (true size is 0.3-10 mm: invisible in a 4 m scene).
SURVEY_SIGMA_DRAW_SCALE = 10.0
SURVEY_COLORS = {"prior": (150, 150, 150), "surveyed": (40, 120, 255), "moved": (235, 50, 40)}


def survey_primitives(tags: list[dict]) -> list[dict]:
    """What the 3D view draws for a survey review, as plain data (the drawing thread hands it to viser).

    Parameters
    ----------
    tags : list of dict
        Per tag: ``id``, ``size`` (m), ``prior`` and ``surveyed`` (``core.geometry.Pose`` or None),
        ``cov_position`` ((3, 3) world-frame position covariance, m^2, or None), ``moved`` (bool).

    Returns
    -------
    list of dict
        ``kind`` "prior" / "surveyed" (a tag-sized box at ``position``, ``wxyz``), "ellipsoid"
        (a unit sphere scaled by ``scale`` along the axes ``wxyz``: the 1-sigma ellipsoid times
        ``SURVEY_SIGMA_DRAW_SCALE``) or "shift" (a segment from the prior to the surveyed position);
        each with ``name`` and ``color``.
    """
    out = []
    for t in tags:
        tid, size = int(t["id"]), float(t["size"])
        color = SURVEY_COLORS["moved" if t.get("moved") else "surveyed"]
        prior, surveyed = t.get("prior"), t.get("surveyed")
        if prior is not None:
            out.append({"kind": "prior", "name": f"/survey/prior/{tid}", "color": SURVEY_COLORS["prior"],
                        "size": size, "position": tuple(prior.t), "wxyz": tuple(rotmat_to_quat(prior.R))})
        if surveyed is None:
            continue
        out.append({"kind": "surveyed", "name": f"/survey/surveyed/{tid}", "color": color, "size": size,
                    "position": tuple(surveyed.t), "wxyz": tuple(rotmat_to_quat(surveyed.R)),
                    "label": f"{tid}" + (" moved" if t.get("moved") else "")})
        C = t.get("cov_position")
        if C is not None and np.all(np.isfinite(C)):
            w, V = np.linalg.eigh(0.5 * (np.asarray(C, float) + np.asarray(C, float).T))
            if np.linalg.det(V) < 0:
                V[:, 0] = -V[:, 0]  # a rotation, not a reflection
            radii = np.sqrt(np.clip(w, 0.0, None)) * SURVEY_SIGMA_DRAW_SCALE
            out.append({"kind": "ellipsoid", "name": f"/survey/sigma/{tid}", "color": color,
                        "position": tuple(surveyed.t), "wxyz": tuple(rotmat_to_quat(V)),
                        "scale": tuple(float(max(r, 1e-4)) for r in radii)})
        if prior is not None:
            out.append({"kind": "shift", "name": f"/survey/shift/{tid}", "color": color,
                        "points": np.array([[prior.t, surveyed.t]], dtype=np.float32)})
    return out


class ThinnedTrack:
    """A trajectory that stays light for hours: points closer than ``min_step_m`` to the last kept
    one are skipped, and past ``max_points`` every other point of the older half is dropped.

    Parameters
    ----------
    min_step_m : float
        Smallest distance between two kept points, m.
    max_points : int
        Most points kept.
    """

    def __init__(self, min_step_m: float = 0.02, max_points: int = 2000):
        self.min_step_m = min_step_m
        self.max_points = max_points
        self._pts: list[np.ndarray] = []
        self.version = 0
        self._segments: tuple[int, np.ndarray] | None = None  # (version, segments) last built

    def add(self, p: np.ndarray) -> bool:
        """Append ``p`` (3,) if far enough from the last point; True when the track changed."""
        if self._pts and np.linalg.norm(p - self._pts[-1]) < self.min_step_m:
            return False
        self._pts.append(np.asarray(p, float).copy())
        if len(self._pts) > self.max_points:
            half = len(self._pts) // 2
            self._pts = self._pts[:half:2] + self._pts[half:]
        self.version += 1
        return True

    def points(self) -> np.ndarray:
        return np.array(self._pts) if self._pts else np.zeros((0, 3))

    def segments(self) -> np.ndarray:
        """(N-1, 2, 3) float32 consecutive segments for viser's line segments; built once per
        version however many viewers draw them (read-only)."""
        cached = self._segments
        if cached is None or cached[0] != self.version:
            pts = self.points().astype(np.float32)
            segs = np.stack([pts[:-1], pts[1:]], axis=1) if len(pts) >= 2 else np.zeros((0, 2, 3), np.float32)
            segs.flags.writeable = False
            cached = self._segments = (self.version, segs)
        return cached[1]

    def __len__(self) -> int:
        return len(self._pts)


def _pq(pose: Pose | None) -> tuple[np.ndarray, np.ndarray] | None:
    return None if pose is None else (pose.t, pose.q_wxyz)


class _Viewer:
    """One browser's own controls and scene handles: a viewer's checkboxes and its "Clear" change
    what that viewer sees, never what another one sees (the websocket port has no token)."""

    def __init__(self, client, viz: Viz3D):
        self.client = client
        self.own_tracks: dict[str, ThinnedTrack] | None = None  # after "Clear": from then on
        self.drawn_version = {k: -1 for k in COLORS}
        self.h_tracks: dict = {}
        self.cleared = False
        self.sent: dict = {}  # what this viewer was last sent (``Viz3D._draw_viewer``): only changes go
        sc, gui = client.scene, client.gui
        # The camera and the IMU axes hang under one frame at the IMU's pose: a pose update is one
        # node's position and orientation, not two nodes' (the camera sits at T_imu_cam under it).
        self.h_rig = sc.add_frame("/rig", show_axes=False, visible=False)
        self.h_cam = sc.add_camera_frustum("/rig/camera", fov=viz.fov_y, aspect=viz.aspect, scale=0.15,
                                           color=COLORS["fused"], visible=False)
        self.h_imu = sc.add_frame("/rig/imu", axes_length=0.12, axes_radius=0.006, visible=False)
        self.h_truth_cam = sc.add_camera_frustum("/truth_camera", fov=viz.fov_y, aspect=viz.aspect, scale=0.1,
                                                 color=COLORS["truth"], visible=False)
        with gui.add_folder("Show"):
            self.cb = {
                "fused": gui.add_checkbox("Fused trajectory", True),
                "tag": gui.add_checkbox("Tag-only trajectory", True),
                "truth": gui.add_checkbox("Ground truth", True),
                "camera": gui.add_checkbox("Camera frustum", True),
                "imu": gui.add_checkbox("IMU axes", True),
            }
            self.btn_clear = gui.add_button("Clear trajectories")
        self.btn_clear.on_click(lambda _e: self.clear(viz))

    def clear(self, viz: Viz3D) -> None:
        """This viewer's trajectories restart empty; the others keep theirs."""
        self.own_tracks = {k: ThinnedTrack(tr.min_step_m, tr.max_points) for k, tr in viz.tracks.items()}
        self.drawn_version = {k: -1 for k in COLORS}
        self.cleared = True
        self.sent = {k: v for k, v in self.sent.items() if not k.startswith("track_visible/")}

    def tracks(self, shared: dict[str, ThinnedTrack]) -> dict[str, ThinnedTrack]:
        return shared if self.own_tracks is None else self.own_tracks


class Viz3D:
    """Runs viser on ``host:port`` and shows the poses it is fed, at ``rate_hz``.

    The tags and the grid are one scene for everybody; the camera, IMU axes, trajectories and
    the "Show" controls are per viewer (``client.scene`` / ``client.gui``), so an anonymous
    websocket client on the viser port changes only its own view.

    ``open()`` binds the port (``OSError`` if it is taken); ``start(context)`` draws the tag map
    and the camera (again when the context changes) and starts the drawing thread.

    Parameters
    ----------
    host, port : str, int
        Where viser listens (the dashboard embeds ``http://<pi>:<port>/`` in an iframe).
    rate_hz : float
        Pose updates a second, each in one ``atomic()`` block per viewer holding only what changed
        (none when nothing did).
    max_points : int
        Most points kept of each trajectory.
    """

    name = "viz3d"

    def __init__(self, host: str = "127.0.0.1", port: int = 8081, *, rate_hz: float = 10.0,
                 max_points: int = 1500, track_period_s: float = 1.0):
        self.host = host
        self.port = port
        self.rate_hz = rate_hz
        self.track_period_s = track_period_s  # trajectories are re-sent this often (whole polylines)
        self.tracks = {k: ThinnedTrack(min_step_m=0.03, max_points=max_points) for k in COLORS}
        self._viewers: dict[int, _Viewer] = {}
        self._viewers_lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.server = None
        self.updates = 0
        self._tagmap_drawn = None
        self.context: OutputContext | None = None
        self.stats = OutputHealth()
        self._poses_lock = threading.Lock()
        # latest Pose of each kind, and T_world_imu of the fused estimate
        self._poses: dict[str, Pose | None] = {"fused": None, "tag": None, "truth": None, "imu": None}
        self._t_fused = 0.0
        # whether a browser has the view open (set by the drawing thread): nothing is drawn for nobody
        self._watched = False
        self._survey: list[dict] = []  # survey_primitives() to show; drawn by the drawing thread
        self._survey_version = 0
        self._survey_drawn = 0
        self._colors: dict[str, np.ndarray] = {}  # per trajectory kind: its segments' colours

    # -- the output protocol (pipeline thread) ----------------------------------------------
    def open(self) -> None:
        """Start viser on ``host:port`` (``port`` becomes the one bound)."""
        import viser

        self.server = viser.ViserServer(host=self.host, port=self.port, label="seapose 3D", verbose=False)
        self.port = self.server.get_port()

    def start(self, context: OutputContext) -> None:
        self.context = context
        if self.server is None:
            self.open()
        if self._thread is None:
            self._build_scene()

    def on_imu(self, sample: ImuSample) -> None:
        now = time.monotonic()
        # unwatched, the fused pose only feeds the trajectory: a few points a second are enough
        rate = self.rate_hz if self._watched else min(self.rate_hz, UNWATCHED_TRACK_HZ)
        if now - self._t_fused < 1.0 / rate or self.context is None:
            return
        self._t_fused = now
        # a display-rate pose: the server's recent estimate serves (no covariance resolved for us)
        recent = self.context.recent_estimate
        est = self.context.estimate() if recent is None else recent(1.0 / rate)
        if est is not None:
            with self._poses_lock:
                self._poses["fused"], self._poses["imu"] = est.T_world_cam, est.T_world_imu

    def on_frame(self, frame: Frame, result: FrameResult) -> None:
        with self._poses_lock:
            if result.tag_pose is not None:
                self._poses["tag"] = result.tag_pose.T_world_cam
            if frame.T_world_cam_true is not None:
                self._poses["truth"] = frame.T_world_cam_true

    def health(self) -> dict:
        state = "running" if self._thread is not None and self._thread.is_alive() else "stopped"
        h = self.stats.to_dict(state)
        h["port"] = self.port
        return h

    def close(self) -> None:
        self.stop()

    # -- the drawing thread -----------------------------------------------------------------
    def _build_scene(self) -> None:
        s = self.server
        s.gui.configure_theme(show_share_button=False, show_logo=False, control_width="small")
        s.scene.set_up_direction("+z")
        s.scene.world_axes.visible = True
        s.scene.add_grid("/grid", width=10.0, height=10.0, cell_size=0.5, plane="xy")
        cam = self.context.calibration.camera
        w, h = cam.image_size
        self.fov_y = 2.0 * math.atan2(h / 2.0, cam.fy)
        self.aspect = w / h
        s.on_client_connect(self._add_viewer)
        s.on_client_disconnect(self._drop_viewer)
        self._draw_tagmap()
        self._thread = threading.Thread(target=self._run, name="viz3d", daemon=True)
        self._thread.start()
        log.info("3D view (viser) on http://%s:%d/", self.host, self.port)

    def _add_viewer(self, client) -> None:
        try:
            viewer = _Viewer(client, self)
        except Exception:  # noqa: BLE001 - a viewer that left while being set up
            log.exception("3D view: setting up viewer %s", getattr(client, "client_id", "?"))
            return
        with self._viewers_lock:
            self._viewers[client.client_id] = viewer

    def _drop_viewer(self, client) -> None:
        with self._viewers_lock:
            self._viewers.pop(client.client_id, None)

    def viewers(self) -> list[_Viewer]:
        with self._viewers_lock:
            return list(self._viewers.values())

    def clear(self) -> None:
        """Every trajectory restarts empty (the server's own action, e.g. a new dive)."""
        for k in self.tracks:
            self.tracks[k] = ThinnedTrack(self.tracks[k].min_step_m, self.tracks[k].max_points)
        for v in self.viewers():
            v.own_tracks = None
            v.drawn_version = {k: -1 for k in COLORS}
            v.cleared = True

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
        if self.server is not None:
            try:
                self.server.stop()
            except Exception:  # noqa: BLE001 - shutting down
                log.exception("stopping viser")

    # -- survey review (any thread) ------------------------------------------------------------
    def show_survey(self, tags: list[dict]) -> None:
        """Show a survey's prior and surveyed tags side by side (``survey_primitives``) until
        ``clear_survey``; drawn by the view's thread at its next update."""
        prims = survey_primitives(tags)
        with self._poses_lock:
            self._survey = prims
            self._survey_version += 1

    def clear_survey(self) -> None:
        with self._poses_lock:
            self._survey = []
            self._survey_version += 1

    def _draw_survey(self) -> None:
        with self._poses_lock:
            prims, version = list(self._survey), self._survey_version
        if version == self._survey_drawn:
            return
        self._survey_drawn = version
        sc = self.server.scene
        try:
            sc.remove_by_name("/survey")
        except Exception:  # noqa: BLE001 - nothing drawn yet
            pass
        if not prims:
            return
        sc.add_frame("/survey", show_axes=False)
        for p in prims:
            if p["kind"] in ("prior", "surveyed"):
                prior = p["kind"] == "prior"
                sc.add_box(p["name"], color=p["color"], dimensions=(p["size"], p["size"], 0.004),
                           wireframe=prior, opacity=None if prior else 0.8, wxyz=p["wxyz"],
                           position=p["position"])
                if not prior:
                    sc.add_label(p["name"] + "/id", p["label"], position=(0.0, 0.0, 0.02))
            elif p["kind"] == "ellipsoid":
                sc.add_icosphere(p["name"], radius=1.0, color=p["color"], subdivisions=2, scale=p["scale"],
                                 opacity=0.35, wxyz=p["wxyz"], position=p["position"])
            else:
                sc.add_line_segments(p["name"], p["points"], p["color"], thickness=3.0,
                                     thickness_units="screen")

    def _draw_tagmap(self) -> None:
        tagmap = self.context.tagmap
        self._tagmap_drawn = tagmap
        s = self.server
        try:
            s.scene.remove_by_name("/tags")
        except Exception:  # noqa: BLE001 - nothing drawn yet
            pass
        s.scene.add_frame("/tags", show_axes=False)
        for tag in tagmap.tags:
            q = rotmat_to_quat(tag.T_world_tag.R)
            s.scene.add_box(f"/tags/{tag.id}", color=(20, 20, 20), dimensions=(tag.size, tag.size, 0.003),
                            wxyz=tuple(q), position=tuple(tag.T_world_tag.t))
            s.scene.add_box(f"/tags/{tag.id}/border", color=(235, 235, 235),
                            dimensions=(tag.size * 1.25, tag.size * 1.25, 0.002), position=(0.0, 0.0, -0.001))
            s.scene.add_label(f"/tags/{tag.id}/id", str(tag.id), position=(0.0, 0.0, 0.01))

    def _run(self) -> None:
        period = 1.0 / self.rate_hz
        next_t = time.monotonic()
        t_tracks = 0.0
        while not self._stop.is_set():
            try:
                redraw = time.monotonic() - t_tracks > self.track_period_s
                self._tick(redraw)
                if redraw:
                    t_tracks = time.monotonic()
            except Exception as exc:  # noqa: BLE001 - the 3D view must never take the server down
                if self.stats.errors == 0:
                    log.exception("3D view update failed")
                self.stats.failed(exc)
                self._stop.wait(1.0)
            # nobody looking: wake only as often as the trajectories take points
            next_t += period if self._watched else max(period, 1.0 / UNWATCHED_TRACK_HZ)
            delay = next_t - time.monotonic()
            if delay < 0:
                next_t = time.monotonic()
                delay = 0
            self._stop.wait(delay)

    def _tick(self, redraw_tracks: bool) -> None:
        ctx = self.context
        if ctx.tagmap is not self._tagmap_drawn:
            self._draw_tagmap()
        self._draw_survey()
        with self._poses_lock:
            latest = dict(self._poses)
        poses = {"fused": _pq(latest["fused"]), "tag": _pq(latest["tag"]), "truth": _pq(latest["truth"])}
        viewers = self.viewers()
        for k, pq in poses.items():
            if pq is not None:
                self.tracks[k].add(pq[0])
                for v in viewers:
                    if v.own_tracks is not None:
                        v.own_tracks[k].add(pq[0])
        # The trajectories keep growing (a browser opened later sees them whole); the poses are
        # drawn only for the browsers that have the view open.
        self._watched = bool(viewers)
        if not viewers:
            return
        T_imu_cam = ctx.calibration.extrinsics.T_imu_cam
        rig = None  # T_world_imu: the camera hangs under it at T_imu_cam
        T_world_cam = latest["fused"] if latest["fused"] is not None else latest["tag"]
        if latest["fused"] is not None and latest["imu"] is not None:
            rig = _pq(latest["imu"])
        elif T_world_cam is not None:  # tag-only: the IMU through the extrinsic
            rig = _pq(T_world_cam @ T_imu_cam.inverse())
        # what every viewer is sent, worked out once a tick
        scene = {"rig": rig, "truth": poses["truth"], "cam_rel": _pq(T_imu_cam),
                 "keys": {"rig_pose": _pose_key(rig), "truth_pose": _pose_key(poses["truth"]),
                          "cam_rel": _pose_key(_pq(T_imu_cam))}}
        for v in viewers:
            try:
                self._draw_viewer(v, scene, redraw_tracks)
            except Exception:  # noqa: BLE001 - a viewer that just left
                log.debug("3D view: drawing for a viewer failed", exc_info=True)
        self.updates += 1
        self.stats.sent("updates")

    def _draw_viewer(self, v: _Viewer, scene: dict, redraw_tracks: bool) -> None:
        """Send ``v`` what changed since its last update, in one ``atomic()`` block; nothing at all
        (not even a wake-up of viser's loop) when nothing did (a camera at rest, a paused replay).

        ``scene``: ``rig`` (T_world_imu as (position, wxyz) or None), ``truth`` (the true camera's),
        ``cam_rel`` (T_imu_cam) and ``keys`` (their ``_pose_key``), the same for every viewer.
        """
        rig, truth = scene["rig"], scene["truth"]
        want = {
            "rig_visible": rig is not None,
            "cam_visible": bool(v.cb["camera"].value),
            "imu_visible": bool(v.cb["imu"].value),
            "truth_visible": truth is not None and bool(v.cb["truth"].value),
            **scene["keys"],
        }
        tracks = v.tracks(self.tracks)
        for k in tracks:
            want[f"track_visible/{k}"] = bool(v.cb[k].value)
        changed = {k for k, val in want.items() if v.sent.get(k, _UNSENT) != val}
        redraw = {k for k, tr in tracks.items()
                  if redraw_tracks and tr.version != v.drawn_version[k] and len(tr) >= 2}
        if not changed and not redraw and not v.cleared:
            return
        c = v.client
        with c.atomic():
            if "cam_rel" in changed:
                v.h_cam.position, v.h_cam.wxyz = scene["cam_rel"]
            if rig is not None and "rig_pose" in changed:
                v.h_rig.position, v.h_rig.wxyz = rig
            for key, h in (("rig_visible", v.h_rig), ("cam_visible", v.h_cam), ("imu_visible", v.h_imu),
                           ("truth_visible", v.h_truth_cam)):
                if key in changed:
                    h.visible = want[key]
            if truth is not None and "truth_pose" in changed:
                v.h_truth_cam.position, v.h_truth_cam.wxyz = truth
            if v.cleared:  # drop this viewer's drawn trajectories; redrawn once they have points
                v.cleared = False
                for h in v.h_tracks.values():
                    h.remove()
                v.h_tracks.clear()
            for k, tr in tracks.items():
                visible = want[f"track_visible/{k}"]
                h = v.h_tracks.get(k)
                if k in redraw:
                    v.drawn_version[k] = tr.version
                    segs = tr.segments()
                    if h is None:
                        v.h_tracks[k] = c.scene.add_line_segments(
                            f"/traj/{k}", segs, COLORS[k], thickness=3.0, thickness_units="screen",
                            visible=visible)
                        continue
                    # the drawn node takes the new polyline: no new node (viser builds a node's
                    # property table when it is made, dearer than the points)
                    h.points = segs
                    h.colors = self._track_colors(k, len(segs))
                if h is not None and f"track_visible/{k}" in changed:
                    h.visible = visible
        v.sent.update(want)

    def _track_colors(self, kind: str, n: int) -> np.ndarray:
        """(n, 2, 3) uint8 of ``kind``'s colour, kept for the last ``n`` asked (read-only)."""
        cached = self._colors.get(kind)
        if cached is None or len(cached) != n:
            cached = np.empty((n, 2, 3), np.uint8)
            cached[:] = COLORS[kind]
            cached.flags.writeable = False
            self._colors[kind] = cached
        return cached


_UNSENT = object()


def _pose_key(pq) -> tuple | None:
    """A drawn pose as compared between updates: 0.1 mm and 1e-4 in the quaternion (0.01 deg), finer
    than the view shows."""
    if pq is None:
        return None
    return tuple(np.round(np.concatenate([pq[0], pq[1]]), 4).tolist())
