"""benchmarks/study_reference_steps.py finds the one 7-Scenes reference step the depth does not support."""
import numpy as np

from mvss_geo.datasets import open_sequence

from conftest import load_benchmark


def _study():
    return load_benchmark("study_reference_steps")


def test_flags_the_kitchen_reference_step_121_122(shared_data):
    study = _study()
    seq = open_sequence(shared_data / "7scenes-redkitchen")
    rows = study.check_reference_steps(seq, voxel=0.02, indices=[119, 120, 121, 122, 123])
    by_index = {r.index: r for r in rows}
    assert by_index[122].moved_m > 0.02 and by_index[122].fitness_refined > by_index[122].fitness_reference + 0.2
    for i in (120, 121, 123):
        assert by_index[i].moved_m < 0.01
    # replacing the step moves every later pose rigidly and leaves the earlier ones
    gt = np.asarray(seq.gt_poses)
    fixed = study.replace_step(gt, 122, by_index[122].T_refined)
    assert np.allclose(fixed[:122], gt[:122])
    assert np.allclose(np.linalg.inv(fixed[121]) @ fixed[122], by_index[122].T_refined, atol=1e-9)
    assert np.allclose(np.linalg.inv(fixed[150]) @ fixed[160], np.linalg.inv(gt[150]) @ gt[160], atol=1e-9)
