#!/usr/bin/env python3
"""Generates the OpenCV reference fixture for voxcap's camera model.

Run once (needs opencv-python-headless and numpy); the outputs are committed:
  - tests/data/calib/easymocap/{intri,extri}.yml: the Caliscope sample's
    cameras written by cv2.FileStorage in EasyMocap's layout (names list,
    K_x, dist_x, R_x Rodrigues, Rot_x, T_x in metres).
  - tests/data/opencv/projections.json: for every camera of every sample
    calibration (and of voxcap's paper16 rig, and one camera with strong
    radial+tangential distortion), points and their cv2.projectPoints pixels.

Usage: python3 tests/data/opencv/make_fixture.py   (from the repository root)
"""
import json, tomllib, os
import numpy as np
import cv2

root = os.path.dirname(os.path.abspath(__file__))
calib = os.path.join(root, '..', 'calib')
rng = np.random.default_rng(20261214)

def cams_anipose():
    t = tomllib.load(open(os.path.join(calib, 'anipose', '7cam.toml'), 'rb'))
    out = []
    for k in sorted((k for k in t if k.startswith('cam_')), key=lambda k: int(k[4:])):
        c = t[k]
        out.append(dict(id=c['name'], size=c['size'], K=np.array(c['matrix'], float), dist=np.array(c['distortions'], float),
                        rvec=np.array(c['rotation'], float), tvec=np.array(c['translation'], float), unit_mm=1.0))
    return out

def cams_caliscope():
    t = tomllib.load(open(os.path.join(calib, 'caliscope', 'camera_array.toml'), 'rb'))
    out = []
    for k in sorted(t['cameras'], key=int):
        c = t['cameras'][k]
        R = np.array(c['rotation'], float)
        out.append(dict(id='cam%d' % c['cam_id'], size=c['size'], K=np.array(c['matrix'], float), dist=np.array(c['distortions'], float),
                        rvec=cv2.Rodrigues(R)[0].ravel(), R=R, tvec=np.array(c['translation'], float), unit_mm=1000.0))
    return out

def cams_voxelpose(name, size):
    j = json.load(open(os.path.join(calib, 'shelf_campus', name)))
    out = []
    for k in sorted(j, key=int):
        c = j[k]
        R = np.array(c['R'], float); T = np.array(c['T'], float).ravel()
        K = np.array([[c['fx'], 0, c['cx']], [0, c['fy'], c['cy']], [0, 0, 1]], float)
        kk = np.array(c['k'], float).ravel(); pp = np.array(c['p'], float).ravel()
        dist = np.array([kk[0], kk[1], pp[0], pp[1], kk[2]])
        out.append(dict(id=k, size=list(size), K=K, dist=dist, rvec=cv2.Rodrigues(R)[0].ravel(), tvec=-R @ T, unit_mm=1.0))
    return out

def cams_paper16():
    t = tomllib.load(open(os.path.join(root, '..', '..', '..', 'config', 'rigs', 'paper16.toml'), 'rb'))
    out = []
    for c in t['camera']:
        K = np.array([[c['fx'], 0, c['cx']], [0, c['fy'], c['cy']], [0, 0, 1]], float)
        R = np.array(c['camera_from_world']['rotation'], float)
        out.append(dict(id=c['id'], size=c['size'], K=K, dist=np.array(c['distortion'], float),
                        rvec=cv2.Rodrigues(R)[0].ravel(), tvec=np.array(c['camera_from_world']['translation_mm'], float), unit_mm=1.0))
    return out

def cam_strong():
    K = np.array([[812.5, 0, 655.25], [0, 808.0, 371.75], [0, 0, 1]], float)
    return [dict(id='strong', size=[1280, 720], K=K, dist=np.array([-0.28, 0.11, 0.0015, -0.0021, -0.02]),
                 rvec=np.array([0.3, -1.1, 0.25]), tvec=np.array([120.0, -340.0, 2500.0]), unit_mm=1.0)]

def points_for(cam, n=25):
    """Points whose normalised coordinates lie inside the image, at 0.5-3 m depth (file units)."""
    K, size = cam['K'], cam['size']
    u = rng.uniform(0, size[0] - 1, n); v = rng.uniform(0, size[1] - 1, n)
    x = (u - K[0, 2]) / K[0, 0]; y = (v - K[1, 2]) / K[1, 1]
    z = rng.uniform(500.0, 3000.0, n) / cam['unit_mm']
    pc = np.stack([x * z, y * z, z], 1)
    R = cv2.Rodrigues(cam['rvec'])[0]
    pw = (pc - cam['tvec']) @ R  # R^T (pc - t)
    return pw

def write_easymocap(cams):
    d = os.path.join(calib, 'easymocap')
    os.makedirs(d, exist_ok=True)
    names = [c['id'] for c in cams]
    for fname, writer in (('intri.yml', 'intri'), ('extri.yml', 'extri')):
        fs = cv2.FileStorage(os.path.join(d, fname), cv2.FILE_STORAGE_WRITE)
        fs.startWriteStruct('names', cv2.FileNode_SEQ)
        for n in names:
            fs.write('', n)
        fs.endWriteStruct()
        for c in cams:
            if writer == 'intri':
                fs.write('K_' + c['id'], c['K'])
                fs.write('dist_' + c['id'], c['dist'].reshape(1, 5))
            else:
                fs.write('R_' + c['id'], c['rvec'].reshape(3, 1))
                fs.write('Rot_' + c['id'], cv2.Rodrigues(c['rvec'])[0])
                fs.write('T_' + c['id'], c['tvec'].reshape(3, 1))
        fs.release()

sets = {
    'anipose': cams_anipose(),
    'caliscope': cams_caliscope(),
    'easymocap': cams_caliscope(),
    'shelf': cams_voxelpose('calibration_shelf.json', (1032, 776)),
    'campus': cams_voxelpose('calibration_campus.json', (360, 288)),
    'paper16': cams_paper16(),
    'strong': cam_strong(),
}
write_easymocap(sets['easymocap'])
fixture = {'opencv_version': cv2.__version__, 'sets': {}}
for name, cams in sets.items():
    entries = []
    for c in cams:
        pw = points_for(c)
        px, _ = cv2.projectPoints(pw.reshape(-1, 1, 3), c['rvec'], c['tvec'], c['K'], c['dist'])
        entries.append({'id': c['id'], 'unit_mm': c['unit_mm'], 'rvec': c['rvec'].tolist(), 'tvec': c['tvec'].tolist(),
                        'K': c['K'].tolist(), 'dist': c['dist'].tolist(), 'size': list(c['size']),
                        'points': pw.tolist(), 'pixels': px.reshape(-1, 2).tolist()})
    fixture['sets'][name] = entries
json.dump(fixture, open(os.path.join(root, 'projections.json'), 'w'), indent=1)
print('wrote', sum(len(v) for v in fixture['sets'].values()), 'cameras')
