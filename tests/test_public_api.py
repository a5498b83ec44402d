"""The public names of the three packages import from the package itself, and the packages stay cheap to import."""
import subprocess
import sys


def test_odometry_api():
    from odometry import Trajectory, available, create

    assert "posegraph" in available() and callable(create) and hasattr(Trajectory, "relative")


def test_mvss_geo_api():
    from mvss_geo import (ConfigError, DataError, RGBDFrame, RGBDSequence, ate, ate_rmse, evaluate_segmenter,
                          open_sequence, read_tum, resize_rgbd, rpe, segmentation_prf, write_tum)
    import mvss_geo
    from mvss_geo.metrics import ate as metrics_ate

    assert ate is metrics_ate and issubclass(DataError, mvss_geo.MvssError)
    assert all(callable(f) for f in (ate_rmse, evaluate_segmenter, open_sequence, read_tum, resize_rgbd, rpe,
                                     segmentation_prf, write_tum))
    assert RGBDFrame and RGBDSequence and ConfigError
    assert set(mvss_geo.__all__) >= {"open_sequence", "ate", "rpe", "segmentation_prf"}


def test_adapt_api():
    from adapt import AdaptConfig, adapt, load_segmenter
    from adapt.mvss.trainer import adapt as trainer_adapt

    assert adapt is trainer_adapt and callable(load_segmenter) and AdaptConfig().pose


def test_packages_import_without_torch():
    code = ("import sys, adapt, mvss_geo, odometry\n"
            "import adapt.cli, mvss_geo.cli, odometry.registry\n"
            "heavy = [m for m in ('torch', 'open3d', 'scipy', 'cv2') if m in sys.modules]\n"
            "assert not heavy, heavy\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
