"""Registry, options and the torch-free import rule of the odometry package."""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from mvss_geo.errors import ConfigError
from odometry.base import RelativePose, check_forward_backward
from odometry.registry import available, create

BUILTIN = ["fusion", "icp", "kiss", "model", "posegraph", "rgbd"]


def test_available_lists_builtin_backends():
    names = available()
    for n in BUILTIN:
        assert n in names


@pytest.mark.parametrize("name", BUILTIN)
def test_create_each_backend(name):
    src = create(name)
    assert src.name == name
    assert callable(src.track) and callable(src.estimate)


def test_create_unknown_and_bad_options():
    with pytest.raises(ConfigError, match="unknown pose backend"):
        create("no-such-backend")
    with pytest.raises(ConfigError, match="unknown method"):
        create("rgbd", method="Bogus")
    with pytest.raises(ConfigError, match="unknown loss criteria"):
        create("rgbd", criteria={"min_fitnes": 0.2})
    with pytest.raises(ConfigError, match="front end"):
        create("posegraph", frontend="kiss")
    with pytest.raises(ConfigError, match="keyframe_sigma_scale"):
        create("posegraph", keyframe_sigma_scale=0)
    with pytest.raises(ConfigError, match="'icp' takes no option no_such_option; its options: method, voxel_sizes"):
        create("icp", no_such_option=1)


def test_odometry_never_imports_torch():
    code = ("import sys, odometry.registry as r\n"
            "for n in ['rgbd','icp','kiss','model','posegraph','fusion']: r.create(n)\n"
            "import odometry.pipeline, odometry.cli.run, odometry.cli.compare\n"
            "bad = [m for m in sys.modules if m == 'torch' or m.startswith('adapt')]\n"
            "assert not bad, bad\n")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)


def _rel(t, deg=0.0):
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("z", deg, degrees=True).as_matrix()
    T[:3, 3] = t
    return RelativePose(T, True, 0.9)


def test_forward_backward_flags_inconsistent_pair():
    fwd = _rel([0.02, 0, 0], 1.0)
    good_bwd = RelativePose(np.linalg.inv(fwd.T_b_a), True, 0.9)
    assert check_forward_backward(fwd, good_bwd).valid
    bad_t = RelativePose(np.linalg.inv(_rel([0.09, 0, 0], 1.0).T_b_a), True, 0.9)  # 7 cm off
    res = check_forward_backward(fwd, bad_t)
    assert not res.valid and "forward-backward" in res.reason
    bad_r = RelativePose(np.linalg.inv(_rel([0.02, 0, 0], 8.0).T_b_a), True, 0.9)  # 7 deg off
    assert not check_forward_backward(fwd, bad_r).valid
    # an invalid half makes the pair invalid, with its reason
    res = check_forward_backward(fwd, RelativePose(np.full((4, 4), np.nan), False, reason="fitness too low"))
    assert not res.valid and res.reason == "fitness too low"
