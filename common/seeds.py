"""The project's named seed streams: every random draw comes from one of these.

A stream is the list numpy's `default_rng` is seeded with, built from the run's seed and
fixed tags, so a draw depends only on (seed, what, which) and never on the order of
evaluation or the number of workers. Each function returns that list; the tags are
constants here so that two kinds of draws can never share a stream by accident (a test
checks the values, which the stored figures and checkpoints depend on).

Frames (per camera frame k of a run with seed s):
    pixel noise         [s, k]
    mark dropout        [s, k, 1]
    image noise         [s, k, 11]          (the rendered camera)
Tasks (training, evaluation; stream, task index i):
    a task              [s, stream, i]      streams: TRAIN_TEACHER 0, TRAIN_NOISY 1,
                                            EVAL 1000.. 1019 (compare's held-out
                                            streams, eval_stream(j))
    its DART noise      [s, stream + 50_000, i]
    its fold            [s, 77, stream, i]  (validation iff the draw < val_fraction)
    label augmentation  [s, 4242]           (the trainer's jitter, drop-out, joint box)
Monte Carlo trial i: [s, 7, i] task, [s, 8, i] faults, [s, 9, i] target motion.
Calibration: [s, 11].
"""

from __future__ import annotations

# A seed is one 32-bit word. numpy's SeedSequence splits a larger int into 32-bit words, so
# seed lo + 2^32 hi would turn pixel noise [seed, k] into [lo, hi, k]: the dropout stream
# [lo, hi, 1] of seed lo at frame hi. Every seed a user types is checked against this.
SEED_LIMIT = 2**32

DROPOUT_TAG = 1
IMAGE_NOISE_TAG = 11

TRAIN_TEACHER_STREAM = 0  # teacher rollouts without noise
TRAIN_NOISY_STREAM = 1  # teacher rollouts with DART noise on the executed command
EVAL_STREAM = 1000  # experiments.evaluation's held-out tasks; training never draws from it
MAX_EVAL_STREAMS = 20  # held-out streams EVAL_STREAM .. EVAL_STREAM + 19 (compare --streams)
BOOTSTRAP_TAG = 4343
DART_NOISE_OFFSET = 50_000  # the DART noise of a task of stream S comes from S + this
FOLD_TAG = 77
AUGMENT_TAG = 4242

MONTECARLO_TASK_STREAM = 7
MONTECARLO_FAULT_STREAM = 8
MONTECARLO_MOTION_STREAM = 9
CALIBRATION_STREAM = 11


def pixel_noise(seed: int, frame: int) -> list[int]:
    """The pixel noise of camera frame `frame`."""
    return [int(seed), int(frame)]


def dropout(seed: int, frame: int) -> list[int]:
    """Whether camera frame `frame` is dropped."""
    return [int(seed), int(frame), DROPOUT_TAG]


def image_noise(seed: int, frame: int) -> list[int]:
    """The rendered image's noise in camera frame `frame`."""
    return [int(seed), int(frame), IMAGE_NOISE_TAG]


def task(seed: int, stream: int, index: int) -> list[int]:
    """Task `index` of a task stream (TRAIN_TEACHER_STREAM, TRAIN_NOISY_STREAM, EVAL_STREAM)."""
    return [int(seed), int(stream), int(index)]


def eval_stream(j: int) -> int:
    """The j-th held-out evaluation stream (0 <= j < MAX_EVAL_STREAMS): EVAL_STREAM + j, so
    the held-out streams are disjoint from the training streams (0, 1) and from each other."""
    if not 0 <= int(j) < MAX_EVAL_STREAMS:
        raise ValueError(f"held-out stream index {j}: must be in [0, {MAX_EVAL_STREAMS})")
    return EVAL_STREAM + int(j)


def bootstrap(seed: int) -> list[int]:
    """The resampling of the evaluation's confidence intervals (experiments.evaluation)."""
    return [int(seed), BOOTSTRAP_TAG]


def dart_noise(seed: int, stream: int, index: int) -> list[int]:
    """The DART command noise of task `index` of `stream` (its own stream, DART_NOISE_OFFSET
    above the task's)."""
    return [int(seed), int(stream) + DART_NOISE_OFFSET, int(index)]


def fold(seed: int, stream: int, index: int) -> list[int]:
    """The draw that puts task `index` of `stream` in the validation fold or not."""
    return [int(seed), FOLD_TAG, int(stream), int(index)]


def augmentation(seed: int) -> list[int]:
    """The trainer's label augmentation (state jitter, mark drop-out, joint-box postures)."""
    return [int(seed), AUGMENT_TAG]


def montecarlo_trial(seed: int, trial: int, stream: int) -> list[int]:
    """Monte Carlo trial `trial`'s draws of one kind (MONTECARLO_*_STREAM)."""
    return [int(seed), int(stream), int(trial)]


def calibration(seed: int) -> list[int]:
    """The calibration procedure's postures and noise."""
    return [int(seed), CALIBRATION_STREAM]
