"""`voxcap export` writes BVH, C3D and TRC files that readers we did not write
open, with the values of the poses JSONL they came from."""
import json

import ezc3d
import numpy as np
import pytest
from bvh import Bvh

from conftest import binary, run

JOINTS = ["root", "breast", "neck", "head", "l_shoulder", "l_elbow", "l_hand", "r_shoulder", "r_elbow",
          "r_hand", "l_hip", "l_knee", "l_ankle", "l_foot", "r_hip", "r_knee", "r_ankle", "r_foot"]
# BVH nodes whose End Site is a skeleton joint.
END_SITE = {"neck": "head", "l_elbow": "l_hand", "r_elbow": "r_hand", "l_ankle": "l_foot", "r_ankle": "r_foot"}


@pytest.fixture(scope="module")
def poses(lab8_session, tmp_path_factory):
    out = tmp_path_factory.mktemp("poses") / "poses.jsonl"
    run(binary("voxcap"), "replay", lab8_session, "--fast", "--poses", out)
    lines = [json.loads(l) for l in out.read_text().splitlines() if l.strip()]
    assert len(lines) > 20
    return out, lines


def world_to_y_up(p):
    x, y, z = p
    return np.array([x, z, -y])


def rot(axis, deg):
    a = np.radians(deg)
    c, s = np.cos(a), np.sin(a)
    return {"X": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]),
            "Y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
            "Z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])}[axis]


def bvh_forward_kinematics(mocap, frame):
    """Joint positions of one frame: standard BVH forward kinematics."""
    glob, out = {}, {}
    for joint in mocap.get_joints():
        name = joint.name
        channels = mocap.joint_channels(name)
        values = mocap.frame_joint_channels(frame, name, channels)
        r = np.eye(3)
        pos = np.array(mocap.joint_offset(name), dtype=float)
        for ch, v in zip(channels, values):
            if ch.endswith("rotation"):
                r = r @ rot(ch[0], v)
            else:
                pos["XYZ".index(ch[0])] += v
        parent = mocap.joint_parent(name)
        if parent is not None:
            pr, pp = glob[parent.name]
            pos = pp + pr @ np.array(mocap.joint_offset(name), dtype=float)
            r = pr @ r
        glob[name] = (r, pos)
        if name in JOINTS:
            out[name] = pos
        end = [c for c in joint.children if c.value and c.value[0] == "End"]
        if end:
            offset = np.array([float(v) for v in end[0].children[0].value[1:4]])
            out[END_SITE[name]] = pos + r @ offset
    return out


def test_bvh_forward_kinematics_reproduces_the_poses(poses, tmp_path):
    src, lines = poses
    out = tmp_path / "poses.bvh"
    run(binary("voxcap"), "export", src, "--format", "bvh", "--out", out)
    mocap = Bvh(out.read_text())
    first = lines[0]["pulse"]
    assert mocap.nframes == lines[-1]["pulse"] - first + 1
    assert mocap.frame_time == pytest.approx(1 / 30, rel=1e-3)
    worst = 0.0
    for pose in lines:
        fk = bvh_forward_kinematics(mocap, pose["pulse"] - first)
        assert sorted(fk) == sorted(JOINTS)
        for j in JOINTS:
            worst = max(worst, np.linalg.norm(fk[j] - world_to_y_up(pose["joints"][j])))
    assert worst < 1.0, f"worst joint error {worst:.4f} mm"


def test_c3d_opens_in_ezc3d_with_labels_rate_and_values(poses, tmp_path):
    src, lines = poses
    out = tmp_path / "poses.c3d"
    run(binary("voxcap"), "export", src, "--format", "c3d", "--out", out)
    c = ezc3d.c3d(str(out))
    point = c["parameters"]["POINT"]
    assert point["USED"]["value"][0] == 18
    assert [l.strip().lower() for l in point["LABELS"]["value"]] == JOINTS
    assert point["UNITS"]["value"][0].strip() == "mm"
    assert point["RATE"]["value"][0] == pytest.approx(30.0, rel=1e-3)
    assert c["header"]["points"]["frame_rate"] == pytest.approx(30.0, rel=1e-3)
    pts = c["data"]["points"]
    n = lines[-1]["pulse"] - lines[0]["pulse"] + 1
    assert pts.shape == (4, 18, n)
    for pose in lines:
        f = pose["pulse"] - lines[0]["pulse"]
        for k, j in enumerate(JOINTS):
            assert np.allclose(pts[:3, k, f], pose["joints"][j], atol=1e-3 * max(1.0, np.abs(pose["joints"][j]).max()))


def test_gaps_are_frames_without_data(poses, tmp_path):
    src, lines = poses
    holed = tmp_path / "holed.jsonl"
    kept = [l for i, l in enumerate(lines) if i not in (5, 6)]
    holed.write_text("".join(json.dumps(l) + "\n" for l in kept))
    stdout = run(binary("voxcap"), "export", holed, "--format", "c3d", "--out", tmp_path / "h.c3d")
    assert "(2 gap frames" in stdout
    pts = ezc3d.c3d(str(tmp_path / "h.c3d"))["data"]["points"]
    f = lines[5]["pulse"] - lines[0]["pulse"]
    assert np.isnan(pts[:3, :, f]).all() and not np.isnan(pts[:3, :, f - 1]).any()
    run(binary("voxcap"), "export", holed, "--format", "bvh", "--out", tmp_path / "h.bvh")
    mocap = Bvh((tmp_path / "h.bvh").read_text())
    assert mocap.nframes == pts.shape[2]
    assert mocap.frames[f] == mocap.frames[f - 1]


def test_trc_has_opensim_header_and_rows(poses, tmp_path):
    src, lines = poses
    out = tmp_path / "poses.trc"
    run(binary("voxcap"), "export", src, "--format", "trc", "--out", out)
    rows = out.read_text().split("\n")
    assert rows[0].split("\t")[:3] == ["PathFileType", "4", "(X/Y/Z)"]
    keys = rows[1].split("\t")
    values = dict(zip(keys, [v.strip() for v in rows[2].split("\t")]))
    n = lines[-1]["pulse"] - lines[0]["pulse"] + 1
    assert keys == ["DataRate", "CameraRate", "NumFrames", "NumMarkers", "Units", "OrigDataRate",
                    "OrigDataStartFrame", "OrigNumFrames"]
    assert float(values["DataRate"]) == pytest.approx(30.0, rel=1e-3)
    assert int(values["NumFrames"]) == n and int(values["NumMarkers"]) == 18 and values["Units"] == "mm"
    assert [m for m in rows[3].split("\t")[2::3]] == JOINTS
    assert rows[4].split("\t")[2:5] == ["X1", "Y1", "Z1"] and rows[5] == ""
    data = [r.split("\t") for r in rows[6:] if r]
    assert len(data) == n
    last = data[-1]
    assert int(last[0]) == n and float(last[1]) == pytest.approx((n - 1) / 30, abs=1e-3)
    for k, j in enumerate(JOINTS):
        got = np.array([float(v) for v in last[2 + 3 * k:5 + 3 * k]])
        assert np.allclose(got, world_to_y_up(lines[-1]["joints"][j]), atol=1e-3)
