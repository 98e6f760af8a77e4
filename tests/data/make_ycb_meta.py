"""Writes the YCB-Video `-meta.mat` fixtures of tests/data_ycb.rs with scipy's MATLAB v5 writer
(an implementation independent of ours). Run: python3 make_ycb_meta.py (needs numpy, scipy)."""
import numpy as np
from scipy.io import savemat


def rot(axis, deg):
    a = np.deg2rad(deg)
    c, s = np.cos(a), np.sin(a)
    if axis == 'x':
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    if axis == 'y':
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


poses = np.zeros((3, 4, 2))
poses[:, :3, 0] = rot('z', 30) @ rot('x', 10)
poses[:, 3, 0] = [0.05, -0.02, 0.8]
poses[:, :3, 1] = rot('y', -45)
poses[:, 3, 1] = [-0.1, 0.03, 1.1]
vertmap = np.arange(6 * 8 * 3, dtype=np.float32).reshape(6, 8, 3) / 100.0
meta = {
    'cls_indexes': np.array([[1.0], [15.0]]),
    'poses': poses,
    'factor_depth': np.array([[10000.0]]),
    'intrinsic_matrix': np.array([[1066.778, 0, 312.9869], [0, 1067.487, 241.3109], [0, 0, 1]]),
    'center': np.array([[300.5, 200.25], [100.0, 50.0]]),
    'vertmap': vertmap,
    'rotation_translation_matrix': np.hstack([np.eye(3), np.array([[0.1], [0.2], [0.3]])]),
    'note': 'fixture',
    'extra': {'a': np.array([[1, 2, 3]], dtype=np.uint8), 'b': 'text'},
    'list': np.array([np.array([[7.0]]), 'x'], dtype=object),
}
savemat('ycb_meta_compressed.mat', meta, do_compression=True)
savemat('ycb_meta_plain.mat', meta, do_compression=False)
