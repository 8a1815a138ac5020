#!/usr/bin/env python3
"""Tracking accuracy over the evaluation sessions of docs/tracking.md.

Renders each session with `simcams render` (raw frames, default noise),
replays it with `voxcap replay --fast --report`, and prints each session's
accuracy after the T-pose and each group's summary: MPJPE (the mean of the
sessions'), the mean of the sessions' p95, the lost framesets (any joint
over 150 mm off) summed, the worst session's MPJPE, and the median of the
sessions' `stage_ms.track` p50.

The 32 sessions (the default `--set all`) are the ones the figures of
docs/tracking.md since 2026-12-20 were measured on:

  cmu-paper16     CMU 131_01 (300 framesets) and 131_03 (320) through
                  paper16, noise seeds 1-8 each (16 sessions)
  cmu-lab8        the same motions through lab8, seeds 1-3 (6)
  builtin-lab8    jacks seeds 1-3, arms 1 and 3, walk 1 and 2 (7)
  builtin-paper16 walk (200), arms (300), jacks (200), seed 1 (3)

A session is rendered into `--work`, replayed, and deleted unless `--keep`
(a paper16 session of 300 framesets is about 1.6 GB raw); one found there
already is replayed as it is. Build first:

  cargo build --workspace --release --locked --bins
  python3 benches/accuracy.py --set cmu-paper16 --json out.json

It takes about 40 s a session on two cores of a 2026 server (render and
replay together); the whole set about 20 minutes.
"""

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
MOTIONS = REPO / "tests" / "data" / "motions"

FRAMES = {"131_01": 300, "131_03": 320, "walk": 200, "arms": 300, "jacks": 200}


def sets():
    cmu = ["131_01", "131_03"]
    return {
        "cmu-paper16": [("paper16", m, s) for m in cmu for s in range(1, 9)],
        "cmu-lab8": [("lab8", m, s) for m in cmu for s in range(1, 4)],
        "builtin-lab8": [("lab8", "jacks", s) for s in (1, 2, 3)]
        + [("lab8", "arms", s) for s in (1, 3)]
        + [("lab8", "walk", s) for s in (1, 2)],
        "builtin-paper16": [("paper16", m, 1) for m in ("walk", "arms", "jacks")],
    }


def motion_arg(motion):
    if motion in ("walk", "arms", "jacks", "tpose"):
        return f"builtin:{motion}"
    return str(MOTIONS / f"{motion}.bvh")


def run(cmd):
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        sys.exit(f"failed ({r.returncode}): {' '.join(cmd)}\n{r.stderr[-2000:]}")


def evaluate(bins, work, rig, motion, seed, keep):
    name = f"{rig}-{motion}-s{seed}"
    session = work / name
    report = work / f"{name}.report.json"
    if not session.exists():
        run([
            str(bins / "simcams"), "render",
            "--rig", str(REPO / "config" / "rigs" / f"{rig}.toml"),
            "--motion", motion_arg(motion),
            "--frames", str(FRAMES[motion]),
            "--seed", str(seed),
            "--codec", "raw",
            "--out", str(session),
        ])
    run([str(bins / "voxcap"), "replay", str(session), "--fast", "--report", str(report)])
    if not keep:
        shutil.rmtree(session)
    r = json.loads(report.read_text())
    acc = r.get("accuracy")
    if acc is None:
        sys.exit(f"{report}: no accuracy (the session has no ground truth?)")
    return {
        "session": name,
        "mpjpe_mm": acc["mpjpe_mm"],
        "p95_mm": acc["p95_mm"],
        "max_mm": acc["max_mm"],
        "lost_frames": acc["lost_frames"],
        "lost_by_joint": acc.get("lost_by_joint", {}),
        "lost_spans": acc.get("lost_spans", []),
        "tunnelled_frames": acc.get("tunnelled_frames", 0),
        "lost_tunnelled": acc.get("lost_tunnelled", 0),
        "track_p50_ms": r["stage_ms"]["track"]["p50"],
    }


def spans_text(spans):
    """A session's lost spans, e.g. `128-148 r_hand 21, r_elbow 3 (tunnelled 9)`."""
    out = []
    for s in spans:
        a, b = s["first_pulse"], s["last_pulse"]
        where = f"{a}" if a == b else f"{a}-{b}"
        joints = ", ".join(f"{j} {n}" for j, n in sorted(s["joints"].items(), key=lambda kv: -kv[1]))
        tunnelled = f" (tunnelled {s['tunnelled']})" if s.get("tunnelled") else ""
        out.append(f"{where} {joints}{tunnelled}")
    return "; ".join(out)


def summary(rows):
    m = [r["mpjpe_mm"] for r in rows]
    by_joint = {}
    for r in rows:
        for j, n in r["lost_by_joint"].items():
            by_joint[j] = by_joint.get(j, 0) + n
    return {
        "sessions": len(rows),
        "lost_by_joint": dict(sorted(by_joint.items(), key=lambda kv: -kv[1])),
        "mpjpe_mm": statistics.fmean(m),
        "mean_p95_mm": statistics.fmean(r["p95_mm"] for r in rows),
        "lost_frames": sum(r["lost_frames"] for r in rows),
        "tunnelled_frames": sum(r["tunnelled_frames"] for r in rows),
        "lost_tunnelled": sum(r["lost_tunnelled"] for r in rows),
        "worst_mpjpe_mm": max(m),
        "over_30_mm": sum(x > 30.0 for x in m),
        "track_p50_ms": statistics.median(r["track_p50_ms"] for r in rows),
    }


def main():
    all_sets = sets()
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--set", default="all", help="all, or a comma list of: " + ", ".join(all_sets))
    ap.add_argument("--work", type=Path, default=REPO / "target" / "accuracy", help="where sessions and reports go")
    ap.add_argument("--bins", type=Path, default=REPO / "target" / "release", help="where simcams and voxcap are")
    ap.add_argument("--keep", action="store_true", help="keep the rendered sessions")
    ap.add_argument("--json", type=Path, help="also write every session's figures and the summaries here")
    a = ap.parse_args()
    names = list(all_sets) if a.set == "all" else a.set.split(",")
    for n in names:
        if n not in all_sets:
            sys.exit(f"--set: unknown set {n!r}, expected all or one of {', '.join(all_sets)}")
    for b in ("simcams", "voxcap"):
        if not (a.bins / b).exists():
            sys.exit(f"{a.bins / b}: not built (cargo build --workspace --release --locked --bins)")
    a.work.mkdir(parents=True, exist_ok=True)
    out = {"sessions": [], "summary": {}}
    for n in names:
        rows = []
        for rig, motion, seed in all_sets[n]:
            r = evaluate(a.bins, a.work, rig, motion, seed, a.keep)
            print(
                f"{r['session']:24} MPJPE {r['mpjpe_mm']:6.1f}  p95 {r['p95_mm']:6.1f}  "
                f"max {r['max_mm']:7.1f}  lost {r['lost_frames']:4}  track p50 {r['track_p50_ms']:5.1f} ms",
                flush=True,
            )
            if r["lost_spans"]:
                print(f"{'':24} lost: {spans_text(r['lost_spans'])}", flush=True)
            rows.append(r)
        s = summary(rows)
        out["sessions"] += rows
        out["summary"][n] = s
        print(
            f"== {n} x{s['sessions']}: {s['mpjpe_mm']:.1f} / {s['mean_p95_mm']:.1f} / {s['lost_frames']} "
            f"(MPJPE / mean p95 / lost; worst {s['worst_mpjpe_mm']:.1f}, {s['over_30_mm']} over 30 mm; "
            f"track p50 {s['track_p50_ms']:.1f} ms)",
            flush=True,
        )
        print(
            f"   hull tunnelled through the true torso: {s['tunnelled_frames']} frames, "
            f"{s['lost_tunnelled']} of the {s['lost_frames']} lost",
            flush=True,
        )
        if s["lost_by_joint"]:
            joints = ", ".join(f"{j} {n}" for j, n in s["lost_by_joint"].items())
            print(f"   frames each joint was over 150 mm off: {joints}", flush=True)
    if a.json:
        a.json.write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
