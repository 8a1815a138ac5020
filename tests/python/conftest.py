"""Shared helpers for the Python integration tests: they run voxcap's real
binaries (built by `cargo build --release --workspace`) in temp dirs and read
what they write with third-party tools (plyfile, ezc3d, bvh readers)."""
import os
import pathlib
import subprocess

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]
TARGET = pathlib.Path(os.environ.get("CARGO_TARGET_DIR", ROOT / "target")) / "release"


def binary(name):
    path = TARGET / name
    if not path.exists():
        pytest.fail(f"{path} is missing: build with `cargo build --release --workspace` first")
    return str(path)


def run(*args, cwd=None):
    p = subprocess.run([str(a) for a in args], cwd=cwd, capture_output=True, text=True)
    if p.returncode != 0:
        raise AssertionError(f"{args} exited {p.returncode}\nstdout:\n{p.stdout}\nstderr:\n{p.stderr}")
    return p.stdout


@pytest.fixture(scope="session")
def lab8_session(tmp_path_factory):
    out = tmp_path_factory.mktemp("sessions") / "arms"
    run(binary("simcams"), "render", "--rig", ROOT / "config/rigs/lab8.toml", "--motion", "builtin:arms",
        "--frames", "40", "--background-frames", "10", "--out", out)
    return out
