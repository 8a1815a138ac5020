"""`voxcap carve` writes a PLY that a PLY library we did not write reads."""
from conftest import ROOT, binary, run
from plyfile import PlyData


def test_carve_writes_a_standard_ply(lab8_session, tmp_path):
    out = tmp_path / "hull.ply"
    stdout = run(binary("voxcap"), "carve", lab8_session, "--frame", "30", "--out", out)
    n = int(stdout.split(": ")[1].split(" surface")[0])
    ply = PlyData.read(str(out))
    v = ply["vertex"]
    assert len(v) == n and n > 1000
    assert [p.name for p in v.properties] == ["x", "y", "z"]
    # Inside the configured volume (mm), a person-sized cloud standing on the floor.
    assert -1000 <= v["x"].min() and v["x"].max() <= 1000
    assert -1000 <= v["y"].min() and v["y"].max() <= 1000
    assert 0 <= v["z"].min() < 100 and 1500 < v["z"].max() <= 2200
