"""`python run.py compare`: the neural servo against its teacher (the chapter's Figs. 10-14).

    python run.py compare [--checkpoint P] [--tasks N] [--streams S] [--workers K] [--out DIR]
                          [--scales 0.5 1 1.5 2 3] [--steps 250] [--ranges fixed|checkpoint]
                          [--family training|rotation]

The evaluation is experiments.evaluation's (N held-out tasks on each of S seed streams
training never draws from, each run by the teacher and the network from the same start, and
the case study in the Drake loop); the figures and the printed summary are
experiments.report_ann's. Step times are measured by benchmarks/ann_step.py. The
per-stream figures are in compare.json's `streams`, the pooled ones (with 95 % intervals)
at its top level and in `pooled`, the worst stream's in `worst_stream`.

Metrics (compare.json, atomic, and printed):
  convergence_rate            network below converge_px at the end, held-out tasks in range
  dq_step_error_rms/max_rad   dq_net,k - dq_teacher,k over the first 60 iterations, each law
                              in its own closed loop from the same start (Fig. 10); per joint
                              (dq_step_error_by_joint): RMS, median |.|, and the fraction
                              within the chapter's 4e-6 rad
  dq_label_error_rms/max_rad  network vs the teacher evaluated at the network's own states
  joint_traj_diff_median_rad  median over tasks of max_{k<60, joint} |q_net,k - q_teacher,k|
"""

import argparse
import dataclasses
import sys
import time
from pathlib import Path

from common import seeds
from common.paths import PROJECT_ROOT
from experiments.cli import (
    MAX_STEPS,
    MAX_TASKS,
    add_batch,
    add_output,
    float_in,
    int_in,
    record_stop_in,
    seed_arg,
)
from experiments.evaluation import (
    EVAL_RANGES,
    FAMILIES,
    EvalJob,
    drake_case_study,
    eval_job,
    held_out_streams,
    summarize_streams,
    summarize_tasks,
    training_streams,
)
from experiments.training.patterns import TaskRanges, run_jobs
from simulation.scenario import AnnParams, load_scenario

SCALE_RESOLUTION = 1000  # displacement scales are told apart to 1e-3


def sweep_offset(scale: float) -> int:
    """The first task index of displacement scale `scale` in (0, 10]: (1 + round(1000 scale))
    x MAX_TASKS, so each scale's tasks (at most MAX_TASKS) are disjoint from every other
    scale's and from the held-out tasks (0..MAX_TASKS), and the same whatever other scales
    are run; below 2^32 (task_rng's bound)."""
    return (1 + int(round(SCALE_RESOLUTION * scale))) * MAX_TASKS


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="run.py compare", description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", default=str(PROJECT_ROOT / "controllers/ann/default.pt"),
                   help="the trained networks (default: %(default)s)")
    p.add_argument("--tasks", type=int_in(1, MAX_TASKS), default=50,
                   help=f"held-out tasks per stream (default: %(default)s; at most {MAX_TASKS})")
    p.add_argument("--streams", type=int_in(1, seeds.MAX_EVAL_STREAMS), default=3,
                   help=f"disjoint held-out seed streams (1..{seeds.MAX_EVAL_STREAMS}; "
                        "default: %(default)s)")
    p.add_argument("--family", choices=FAMILIES, default="training",
                   help="held-out family: training (the case-study ranges) or rotation (the "
                   "start turned 60-120 deg about the optical axis) (default: %(default)s)")
    p.add_argument("--sweep-tasks", type=int_in(1, MAX_TASKS), default=20,
                   help="tasks per displacement scale (default: %(default)s)")
    p.add_argument("--scales", type=float_in(0.0, 10.0, lo_open=True), nargs="+",
                   default=[0.5, 1.0, 1.5, 2.0, 3.0],
                   help="displacement scales in (0, 10] (1 = the training range; default: "
                        "%(default)s)")
    p.add_argument("--steps", type=int_in(1, MAX_STEPS), default=250,
                   help=f"frames per rollout (default: %(default)s; at most {MAX_STEPS})")
    add_batch(p, workers=2)  # --workers, --backend, --address (experiments.parallel)
    p.add_argument("--seed", type=seed_arg, default=12345,
                   help="evaluation seed, in [0, 2^32) (default: %(default)s)")
    add_output(p, "out/compare")  # --out, --quiet (alias --no-progress)
    p.add_argument("--no-drake", action="store_true", help="skip the Drake-loop case study")
    p.add_argument("--newton-steps", type=int, default=AnnParams().newton_steps,
                   choices=range(4), metavar="0..3",
                   help="refine the network's joint map by this many steps with the forward "
                   "Jacobian J_C (default: controller.ann.newton_steps's; 0: the network "
                   "alone; the mean-gain baseline always runs with 0)")
    p.add_argument("--no-baselines", action="store_true",
                   help="skip the constant mean-gain baseline (every network replaced by its "
                   "mean training label) on the same held-out tasks")
    p.add_argument("--ranges", choices=("fixed", "checkpoint"), default="fixed",
                   help="held-out task ranges: fixed (EVAL_RANGES) or the checkpoint's "
                        "training ranges (default: %(default)s)")
    return p


def main(argv: list[str]) -> int:
    args = parser().parse_args(argv)
    milli = [int(round(SCALE_RESOLUTION * s)) for s in args.scales]
    if len(set(milli)) < len(milli) or min(milli) < 1:
        print(f"error: --scales {args.scales}: scales must be >= 0.001 and differ by at least "
              f"0.001 (each scale has its own held-out tasks)", file=sys.stderr)
        return 2
    from common.io import atomic_write_json
    from experiments import parallel

    parallel.use_backend(args.backend, args.address)
    from controllers.ann.checkpoint import CheckpointError, load_checkpoint

    try:
        _, meta = load_checkpoint(args.checkpoint)
    except CheckpointError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    prov = meta["provenance"]
    cfg = prov["config"]
    base = load_scenario(cfg["scenario"])
    ranges = EVAL_RANGES if args.ranges == "fixed" else TaskRanges(**cfg["ranges"])
    teacher = meta["teacher"]
    used = training_streams(prov)
    try:
        streams = held_out_streams(args.streams, prov)
    except ValueError as e:
        print(f"error: {args.checkpoint}: {e}", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    record_stop_in(out / "compare.json", "compare", checkpoint=args.checkpoint)
    print(f"compare: {args.checkpoint}, {args.tasks} held-out tasks x {len(streams)} streams "
          f"{streams}, seed {args.seed} -> {out}/", flush=True)
    progress = not args.quiet
    ck = str(Path(args.checkpoint).resolve())

    def jobs_for(path, scale, n, offset=0, stream=seeds.EVAL_STREAM):
        return [EvalJob(path, base, teacher, ranges, args.seed, offset + i, args.steps, scale,
                        stream=stream, family=args.family, newton_steps=args.newton_steps)
                for i in range(n)]

    t0 = time.perf_counter()
    case = run_jobs([EvalJob(ck, base, teacher, ranges, args.seed, -1, args.steps, 1.0, True)],
                    1, "case study", False, eval_job)[0]
    all_jobs = [j for st in streams for j in jobs_for(ck, 1.0, args.tasks, stream=st)]
    all_res = run_jobs(all_jobs, args.workers, f"held-out tasks ({len(streams)} streams)",
                       progress, eval_job)
    main_res = all_res[: args.tasks]  # the first stream (figures, the x1.0 sweep row)
    by_stream = summarize_streams(all_res, args.seed)
    summary = by_stream["pooled"]
    sweep = {}
    for sc in args.scales:
        res = main_res[: args.sweep_tasks] if sc == 1.0 else run_jobs(
            jobs_for(ck, sc, args.sweep_tasks, offset=sweep_offset(sc)), args.workers,
            f"scale {sc}", progress, eval_job)
        sweep[sc] = {k: v for k, v in summarize_tasks(res).items()
                     if k in ("tasks", "convergence_rate", "teacher_convergence_rate",
                              "final_error_px_median", "ood_max")}
    eval_time = time.perf_counter() - t0
    drake = {} if args.no_drake else drake_case_study(args.checkpoint, base, teacher)
    baselines = {"teacher": {  # the analytic teacher against itself: zero by definition
        "convergence_rate": summary["teacher_convergence_rate"],
        "worst_stream_convergence_rate": min(st["teacher_convergence_rate"]
                                             for st in by_stream["streams"]),
        "dq_step_error_rms_rad": 0.0, "joint_traj_diff_median_rad": 0.0}}
    if not args.no_baselines and meta["form"] == "factored":
        jobs = [dataclasses.replace(j, law="mean_gain", newton_steps=0) for j in all_jobs]
        bres = run_jobs(jobs, args.workers, "mean-gain baseline", progress, eval_job)
        b = summarize_streams(bres, args.seed)
        baselines["mean_gain"] = {
            **{k: b["pooled"][k] for k in ("tasks", "convergence_rate",
                                             "teacher_convergence_rate",
                                             "dq_step_error_rms_rad", "dq_step_error_max_rad",
                                             "joint_traj_diff_median_rad", "ci95",
                                             "failed_tasks")},
            "streams": b["streams"], "worst_stream": b["worst_stream"]}
    metrics = {
        "checkpoint": args.checkpoint, "teacher": teacher,
        **summary,
        "checkpoint_train_time_s": prov.get("train_time_s"),
        "checkpoint_generation_time_s": prov.get("generation_time_s"),
        "checkpoint_pipeline_time_s": (prov.get("train_time_s") or 0)
        + (prov.get("generation_time_s") or 0),
        "checkpoint_created": prov.get("created"),
        "evaluation_ranges": dataclasses.asdict(ranges),
        "evaluation_ranges_source": args.ranges,
        "training_streams": sorted(used),
        "family": args.family,
        "streams": by_stream["streams"], "worst_stream": by_stream["worst_stream"],
        "pooled": summary, "baselines": baselines, "form": meta["form"],
        "newton_steps": args.newton_steps, "rollout_steps": args.steps,
        "network_metrics": meta.get("metrics", {}),
        "case_study": summarize_tasks([case]),
        "displacement_sweep": {str(k): v for k, v in sweep.items()},
        "drake_case_study": drake,
        "chapter_target_dq_rad": 4e-6,
        "evaluation_seed": args.seed, "evaluation_streams": streams,
        "evaluation_time_s": eval_time,
    }
    atomic_write_json(out / "compare.json", metrics)
    from experiments.report_ann import format_compare, write_compare_figures

    write_compare_figures(out, case, main_res, sweep, teacher)
    print(format_compare(metrics))
    print(f"outputs             {out}/")
    return 0




if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
