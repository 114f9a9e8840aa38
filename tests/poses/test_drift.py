"""Poses with odometry drift (issue 29): the generator's perturbation, the revisit check that
sees it, the refinement that fixes it (real small_gicp + GTSAM on a real rendered tour)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from topofield.cli import main
from topofield.scan.check import check_scan
from topofield.scan.formats import read_native
from topofield.scan.ground_truth import EXACT_POSES, load_exact_poses
from topofield.scan.synthetic import SyntheticConfig, write_synthetic_scan
from topofield.scan.synthetic.perturb import depth_sigma

# the default tour (every room, back through the hallway: it revisits places), small frames
TOUR = {"seed": 21, "frames": 150, "width": 128, "height": 96}


@pytest.fixture(scope="module")
def tours(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """(exact scan, the same tour with depth noise x1 and 1 % drift), written once."""
    root = tmp_path_factory.mktemp("drift")
    exact = write_synthetic_scan(root / "exact", SyntheticConfig(**TOUR))
    drifted = write_synthetic_scan(
        root / "drifted", SyntheticConfig(**TOUR, depth_noise=1.0, pose_drift=0.01)
    )
    return exact, drifted


def _errors(poses: np.ndarray, truth: np.ndarray) -> np.ndarray:
    return np.linalg.norm(poses[:, :3, 3] - truth[:, :3, 3], axis=1)


def test_perturbed_scan_records_drift_and_noise_and_keeps_the_exact_poses(
    tours: tuple[Path, Path],
) -> None:
    exact_dir, drift_dir = tours
    assert not (exact_dir / EXACT_POSES).exists()  # an unperturbed scan is as before
    assert load_exact_poses(exact_dir) is None
    exact, drifted = read_native(exact_dir), read_native(drift_dir)
    truth = load_exact_poses(drift_dir)
    assert truth is not None
    np.testing.assert_allclose(truth, exact.poses, atol=1e-6)  # the frames' true poses
    err = _errors(drifted.poses, truth)
    assert err[0] < 1e-6  # odometry starts where the robot does
    assert err.mean() > 0.15  # this seed: 0.25 m mean over a 40 m walk
    # depth: 5-10 % dropout and noise of the model's size (quantised to 1 mm by the writer)
    a, b = exact[60].depth, drifted[60].depth
    both = (a > 0) & (b > 0)
    dropped = float(np.mean((a > 0) & (b == 0)) / np.mean(a > 0))
    assert 0.04 <= dropped <= 0.13
    sigma = depth_sigma(a[both], 1.0)
    ratio = float(np.std((b[both] - a[both]) / np.maximum(sigma, 1e-3)))
    assert 0.5 < ratio < 1.5


def test_scan_check_flags_the_drifting_scan_and_not_the_exact_one(
    tours: tuple[Path, Path],
) -> None:
    exact_dir, drift_dir = tours
    exact = check_scan(read_native(exact_dir), max_frames=20)
    drifted = check_scan(read_native(drift_dir), max_frames=20)
    assert exact.consistency is not None and drifted.consistency is not None
    assert exact.consistency["revisits_measured"] >= 2
    assert not exact.consistency["drifting"] and exact.ok
    assert exact.consistency["worst_m"] < 0.05
    assert drifted.consistency["drifting"]
    # a warning that says what to do; the scan stays usable (uploads keep it, builds run)
    assert any("--refine-poses" in w for w in drifted.warnings) and drifted.ok
    assert "global consistency" in drifted.to_text()


def test_scan_refine_writes_a_scan_whose_poses_agree_with_the_exact_ones(
    tours: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    _, drift_dir = tours
    out = tmp_path / "refined"
    assert main(["scan", "refine", str(drift_dir), str(out)]) == 0
    assert "loop closures" in capsys.readouterr().out
    truth = load_exact_poses(drift_dir)
    assert truth is not None
    before = _errors(read_native(drift_dir).poses, truth)
    refined = read_native(out)  # a normal scan
    after = _errors(refined.poses, truth)
    assert np.median(after) <= 0.05
    assert np.median(after) < np.median(before) / 3
    report = json.loads((out / "refine.json").read_text())
    assert report["loop_closures"] >= 1 and report["frames"] == len(refined)
    # and the check no longer sees drift
    check = check_scan(refined, max_frames=10)
    assert check.consistency is not None and not check.consistency["drifting"]


def test_without_the_poses_extra_refine_is_one_clear_error_and_check_says_so(
    tours: tuple[Path, Path],
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    _, drift_dir = tours
    monkeypatch.setitem(sys.modules, "gtsam", None)  # import gtsam raises ImportError
    monkeypatch.setitem(sys.modules, "small_gicp", None)
    assert main(["scan", "refine", str(drift_dir), str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "topofield[poses]" in err[0]
    assert not (tmp_path / "out").exists()
    report = check_scan(read_native(drift_dir), max_frames=5)
    assert report.consistency is None
    assert report.consistency_note is not None and "topofield[poses]" in report.consistency_note


def test_the_generators_drift_is_about_one_percent_of_the_distance() -> None:
    """drift 0.01 records ~1 % of the distance: a mean error of 0.15-0.4 m over these ~38 m
    tours and no tour far off it (regression: an 8 % per-scan scale error drifted seed 9602 by
    0.82 m mean, 1.36 m max)."""
    from topofield.scan.synthetic.apartment import generate_apartment
    from topofield.scan.synthetic.perturb import DRIFT_STREAM, drift_poses
    from topofield.scan.synthetic.trajectory import plan_trajectory

    means = []
    for seed in (21, 9103, 9601, 9602):
        config = SyntheticConfig(seed=seed, pose_drift=0.01)
        exact = plan_trajectory(generate_apartment(config), config)
        recorded = drift_poses(exact, 0.01, np.random.default_rng(seed + DRIFT_STREAM))
        err = _errors(recorded, exact)
        walk = float(np.linalg.norm(np.diff(exact[:, :3, 3], axis=0), axis=1).sum())
        assert err.mean() <= 0.5 and err.max() <= 0.03 * walk, seed
        means.append(float(err.mean()))
    assert 0.15 <= np.mean(means) <= 0.4
