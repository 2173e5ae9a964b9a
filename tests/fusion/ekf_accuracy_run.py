"""Accuracy benchmark of the EKF on the simulated rig (not a unit test: minutes per run).

Usage, from the repo root:
    .venv/bin/python -m tests.fusion.ekf_accuracy_run --scenario tank --seeds 0 1 2 --duration 60
Prints one JSON line per run and a summary; the figures of issue 5's "Done when" list.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from dataclasses import replace

import numpy as np

from fusion import evaluation
from fusion.filter import FilterOptions
from fusion.pipeline import PipelineOptions, run_headless


def one_run(scenario: str, seed: int, duration: float, fopts: FilterOptions, report: str | None) -> dict:
    from drivers.sim.rig import SimRig

    rig = SimRig(scenario, seed=seed, duration_s=duration, realtime=False)
    frames = []
    t0 = time.perf_counter()
    res = run_headless(rig, options=PipelineOptions(filter=fopts, dead_reckoning=True),
                       on_frame=frames.append, report_dir=report)
    wall = time.perf_counter() - t0
    # Also: the fused state at each exposure instant after that frame's update (FrameUpdate.estimate).
    fused_at = [f.update.estimate.T_world_cam if f.update is not None and f.update.estimate is not None
                else None for f in frames]
    P_at = [f.update.estimate.P if f.update is not None and f.update.estimate is not None else None
            for f in frames]
    held = evaluation.hold([f.tag_pose.T_world_cam if f.tag_pose is not None else None for f in frames])
    m_at = evaluation.evaluate([f.t_ns for f in frames], fused_at, P_at, held,
                               [f.imu_only_T_world_cam for f in frames], [f.truth for f in frames],
                               [f.tag_pose is not None for f in frames])
    acc = res.summary.get("accuracy", {})
    st = res.summary.get("filter", {})

    def pick(m):
        w, o, v = m["whole_run"], m["outages"], m["tags_in_view"]
        return {
            "fused_rmse_m": w["fused"]["position_rmse_m"], "fused_max_m": w["fused"]["position_max_m"],
            "fused_orient_rmse_deg": w["fused"]["orientation_rmse_deg"],
            "tag_only_rmse_m": w["tag_only"]["position_rmse_m"],
            "in_view_fused_rmse_m": v["fused"]["position_rmse_m"],
            "in_view_tag_only_rmse_m": v["tag_only"]["position_rmse_m"],
            "outage_frames": o["fused"]["n_frames"],
            "outage_fused_rmse_m": o["fused"]["position_rmse_m"],
            "outage_fused_max_m": o["fused"]["position_max_m"],
            "outage_tag_only_rmse_m": o["tag_only"]["position_rmse_m"],
            "outage_imu_only_rmse_m": o["imu_only"]["position_rmse_m"],
            "outage_ratio": o["fused_to_tag_only_rmse"],
            "outage_windows": [(round(w_["start_s"], 2), w_["duration_s"], w_["fused_at_reacquisition_m"],
                                w_["fused_max_1s_after_m"]) for w_ in o["windows"] if w_["duration_s"] > 1],
            "nees": m["nees_position"]["mean"],
        }

    return {"scenario": scenario, "seed": seed, "duration_s": duration, "wall_s": round(wall, 1),
            "speedup": res.summary.get("speedup"), "published": pick(acc) if acc else None,
            "at_exposure": pick(m_at), "reinit": st.get("reinit_count"), "counts": st.get("counts")}


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenario", default="tank")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--pixel-sigma", type=float, default=None)
    ap.add_argument("--measurement", default="corners")
    ap.add_argument("--report", default=None)
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    fo = FilterOptions(tag_measurement=args.measurement)
    if args.pixel_sigma is not None:
        fo = replace(fo, pixel_sigma_px=args.pixel_sigma)
    rows = []
    for s in args.seeds:
        r = one_run(args.scenario, s, args.duration, fo, args.report)
        print(json.dumps(r), flush=True)
        rows.append(r)
    keys = ["fused_rmse_m", "fused_orient_rmse_deg", "in_view_fused_rmse_m", "in_view_tag_only_rmse_m",
            "outage_ratio", "outage_fused_max_m", "nees"]
    for which in ("published", "at_exposure"):
        vals = {k: [r[which][k] for r in rows if r[which] and r[which][k] is not None] for k in keys}
        print(which, json.dumps({k: (round(float(np.max(v)), 4) if v else None) for k, v in vals.items()}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
