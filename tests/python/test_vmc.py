"""VMC over OSC, read by python-osc (a library we did not write): one bundle
per pose with the VMC addresses, the Hips at the root's position in Unity's
frame, unit quaternions and the exposure time."""
import json
import socket
import subprocess

from pythonosc.osc_bundle import OscBundle

from conftest import ROOT, binary


def test_vmc_bundles_parse_in_python_osc(lab8_session, tmp_path):
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(3.0)
    config = tmp_path / "voxcap.toml"
    config.write_text(f'[rig]\nfile = "{ROOT / "config/rigs/lab8.toml"}"\n\n'
                      f'[outputs]\nosc = [{{ target = "127.0.0.1:{sock.getsockname()[1]}" }}]\n')
    poses = tmp_path / "poses.jsonl"
    p = subprocess.Popen([binary("voxcap"), "replay", str(lab8_session), "--config", str(config), "--fast",
                          "--poses", str(poses), "--serve", "127.0.0.1:0"],
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    packets = []
    try:
        while True:
            packets.append(sock.recv(65536))
    except socket.timeout:
        pass
    assert p.wait(timeout=60) == 0
    lines = [json.loads(l) for l in poses.read_text().splitlines() if l.strip()]
    assert len(lines) > 10
    assert len(packets) == len(lines)
    for pkt, pose in zip(packets, lines):
        assert OscBundle.dgram_is_bundle(pkt)
        msgs = [m for m in OscBundle(pkt)]
        by_addr = {}
        for m in msgs:
            by_addr.setdefault(m.address, []).append(m.params)
        assert by_addr["/VMC/Ext/Root/Pos"] == [["root", 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]]
        assert by_addr["/VMC/Ext/OK"] == [[1]]
        bones = {b[0]: b[1:] for b in by_addr["/VMC/Ext/Bone/Pos"]}
        assert len(bones) == 19 and {"Hips", "Spine", "Chest", "Head", "LeftUpperArm", "RightLowerLeg"} <= set(bones)
        x, y, z = pose["joints"]["root"]
        hips = bones["Hips"]
        assert abs(hips[0] + x / 1000) < 1e-4 and abs(hips[1] - z / 1000) < 1e-4 and abs(hips[2] + y / 1000) < 1e-4
        for b in bones.values():
            assert abs(sum(v * v for v in b[3:7]) - 1.0) < 1e-3
        assert abs(by_addr["/VMC/Ext/T"][0][0] - pose["t_us"] / 1e6) < 1e-3
