"""Monte Carlo evaluation: N seeded random servo tasks per controller, with fault sweeps.

    python run.py montecarlo [--controller ibvs|rives|ann|all] [--trials N] [--seed S]
        [--scenario NAME] [--set KEY=VALUE ...] [--sweep KEY=v1,v2,...] [--duration S]
        [--stop-after S|none] [--kinematic] [--workers K] [--backend local|ray]
        [--address ADDR] [--out DIR] [--resume]

Trial i draws its task from `np.random.default_rng([seed, 7, i])` around the scenario's
task (`experiments.sampling.MONTECARLO_RANGES`): the desired posture, the target's pose in
front of the desired camera and the start offset; where the scenario moves its target, the
motion too. The same trial index gives the same task for every controller and every sweep
point (common random numbers), and the results do not depend on the backend or the worker count.

Fault levels are scenario keys (faults.pixel_noise_px, faults.latency_frames, faults.dropout,
faults.depth_error, faults.torque_limit_scale, ...). Two keys have Monte Carlo meanings when
given a scalar: `faults.intrinsics_error=f` gives each of (fx, fy, cx, cy) an error of +-f
with a per-trial random sign, and `target.speed_mps=s` moves the target linearly at s m/s in a
per-trial random direction in the desired camera's image plane. Each `--sweep` key is varied
alone, the others staying at the baseline (scenario + --set).

A trial has converged when it ended without a fault and its TRUE final error (noise-free
projection from the final posture) is below the scenario's converge_px (`judge`). A trial
stops once its measured error held below converge_px for --stop-after s; that reads the
measured error, which pixel noise keeps near its floor, so a noisy trial stops later and
with a smaller true error than a clean one: to compare final errors across conditions, take
them at one horizon (`--stop-after none`: every trial runs to --duration). Each row also
holds the true settling time (`true_time_to_converge_s`: from when the true error stays
below converge_px).

The jobs of the package: `trials` (drawing), `judge` (running and judging one trial),
`summary` (statistics), `stream` (trials.jsonl, run.json, CSV), `cli` (the command); the
trials run on `experiments.parallel` (local pool or Ray).

Outputs in --out: trials.jsonl (streamed, one line per finished trial), run.json (the
fingerprint --resume checks), and at the end (atomic) trials.csv, summary.json, summary.txt
and figures (success rate against each swept key; the distribution of final errors).
summary.json writes a non-finite statistic as the string "inf" ("-inf", "nan"; null is "no
data"); `read_summary` reads it back as the float.
"""

import experiments.montecarlo.judge as judge
from experiments.montecarlo.cli import (
    check_controllers,
    check_kinematic,
    fingerprint,
    main,
    make_config,
    make_configs,
    parse_args,
    parse_sweep,
    split_special,
)
from experiments.montecarlo.judge import (
    SETTLED_STATUSES,
    _judge,
    _run_kinematic,
    run_trial,
    true_feature_error_px,
)
from experiments.montecarlo.stream import (
    CSV_FIELDS,
    NONFINITE_TEXT,
    STREAM_NAME,
    ResumeError,
    encode_summary,
    read_stream,
    read_summary,
    rows_to_csv,
    write_outputs,
)
from experiments.montecarlo.summary import (
    EXCEPTION_STATUSES,
    VOLATILE_STATS,
    build_summary,
    summarize_rows,
)
from experiments.montecarlo.trials import (
    FAULT_STREAM,
    INTRINSICS_KEY,
    MAX_DRAWS,
    MOTION_STREAM,
    SPEED_KEY,
    TASK_STREAM,
    Config,
    Job,
    apply_fault_levels,
    draw_trial_scenario,
    trial_key,
    trial_rng,
)

__all__ = [
    "CSV_FIELDS", "EXCEPTION_STATUSES", "FAULT_STREAM", "INTRINSICS_KEY", "MAX_DRAWS",
    "MOTION_STREAM", "NONFINITE_TEXT", "SETTLED_STATUSES", "SPEED_KEY", "STREAM_NAME",
    "TASK_STREAM", "VOLATILE_STATS", "Config", "Job", "ResumeError", "_judge",
    "_run_kinematic", "apply_fault_levels", "build_summary", "check_controllers",
    "check_kinematic", "draw_trial_scenario", "encode_summary", "fingerprint", "judge", "main",
    "make_config", "make_configs", "parse_args", "parse_sweep", "read_stream", "read_summary",
    "rows_to_csv", "run_trial", "split_special", "summarize_rows", "trial_key", "trial_rng",
    "true_feature_error_px", "write_outputs",
]
