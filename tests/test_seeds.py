"""The named seed streams (common/seeds.py) are the literal streams the code drew from before
they were named: the stored figures, reference trajectories and checkpoints depend on them."""

import numpy as np
import pytest

from common import seeds


def test_named_streams_are_the_old_literal_lists():
    s, k, i = 12345, 17, 4
    assert seeds.pixel_noise(s, k) == [s, k]  # vision.marks, the mark detector
    assert seeds.dropout(s, k) == [s, k, 1]  # the projector's and the detector's dropout
    assert seeds.image_noise(s, k) == [s, k, 11]  # the rendered image's noise
    assert seeds.task(s, 0, i) == [s, 0, i] and seeds.task(s, 1000, i) == [s, 1000, i]
    assert seeds.dart_noise(s, 1, i) == [s, 1 + 50_000, i]  # was `stream + 50_000`
    assert seeds.fold(s, 1, i) == [s, 77, 1, i]
    assert seeds.augmentation(s) == [s, 4242]  # was `[cfg.seed, 4242]`
    assert seeds.montecarlo_trial(s, i, seeds.MONTECARLO_TASK_STREAM) == [s, 7, i]
    assert seeds.montecarlo_trial(s, i, seeds.MONTECARLO_FAULT_STREAM) == [s, 8, i]
    assert seeds.montecarlo_trial(s, i, seeds.MONTECARLO_MOTION_STREAM) == [s, 9, i]
    assert seeds.calibration(s) == [s, 11]
    assert (seeds.TRAIN_TEACHER_STREAM, seeds.TRAIN_NOISY_STREAM, seeds.EVAL_STREAM) == (0, 1,
                                                                                        1000)


def test_the_code_draws_from_the_named_streams():
    """Each user of a stream gives the draw of default_rng(<the old literal list>)."""
    from diagrams.mark_detector import image_noise_rng
    from experiments.montecarlo.trials import trial_rng
    from experiments.training.patterns import task_rng

    def same(a, b):
        np.testing.assert_array_equal(a.normal(size=5), b.normal(size=5))

    same(image_noise_rng(3, 9), np.random.default_rng([3, 9, 11]))
    same(trial_rng(3, 9, 8), np.random.default_rng([3, 8, 9]))
    same(task_rng(3, 1000, 9), np.random.default_rng([3, 1000, 9]))


def test_streams_of_different_kinds_never_coincide():
    """Two kinds of draws with the same (seed, index) get different seed lists."""
    s, i = 0, 3
    lists = [tuple(f(s, i)) for f in (seeds.pixel_noise, seeds.dropout, seeds.image_noise)]
    lists += [tuple(seeds.task(s, st, i)) for st in (0, 1, 1000)]
    lists += [tuple(seeds.dart_noise(s, st, i)) for st in (0, 1)]
    lists += [tuple(seeds.fold(s, st, i)) for st in (0, 1)]
    lists += [tuple(seeds.montecarlo_trial(s, i, st)) for st in (7, 8, 9)]
    lists += [tuple(seeds.augmentation(s)), tuple(seeds.calibration(s))]
    assert len(set(lists)) == len(lists)


def test_a_seed_above_one_word_would_alias_another_stream_and_is_refused():
    """numpy splits seed lo + 2^32 hi into the words [lo, hi]: that seed's pixel noise at
    frame 1 would be seed lo's dropout draw at frame hi. So a scenario seed and calibrate's
    --seed stop at 2^32 - 1 (the others were bounded already: test_bad_input,
    test_study_compare)."""
    import subprocess
    import sys
    from pathlib import Path

    from simulation.scenario import ScenarioError, load_scenario

    lo, hi = 5, 3
    alias = np.random.default_rng(seeds.pixel_noise(lo + 2**32 * hi, 1)).normal(size=4)
    np.testing.assert_array_equal(alias,
                                  np.random.default_rng(seeds.dropout(lo, hi)).normal(size=4))
    assert seeds.SEED_LIMIT == 2**32
    assert load_scenario("case_study", [f"seed={2**32 - 1}"]).seed == 2**32 - 1
    with pytest.raises(ScenarioError, match=r"'seed' must be in \[0, 2\^32\), got 4294967296"):
        load_scenario("case_study", [f"seed={2**32}"])
    root = Path(__file__).resolve().parents[1]
    r = subprocess.run([sys.executable, str(root / "run.py"), "calibrate", "--seed", str(2**32)],
                       capture_output=True, text=True, cwd=root, timeout=120)
    assert r.returncode == 2 and "--seed" in r.stderr and "4294967296" in r.stderr, r.stderr
