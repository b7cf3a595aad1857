"""`python run.py compare`: the neural servo against its teacher (the chapter's Figs. 10-14).

    python run.py compare [--checkpoint P] [--tasks N] [--workers K] [--out DIR]
                          [--forms P1 P2 ...] [--scales 0.5 1 1.5 2 3] [--steps 250]

Held-out tasks come from a seed stream disjoint from training's (EVAL_STREAM), drawn from
fixed ranges (EVAL_RANGES: the case-study family's, the `TaskRanges()` defaults), whatever
ranges the checkpoint was trained on (`--ranges checkpoint`: the checkpoint's own). Every
task is run twice in the kinematic loop from the same start: once by the teacher law, once
by the network. The case study also runs in the Drake loop
(simulation.simulate.simulate_task) with both laws.

Metrics (compare.json, atomic, and printed):
  convergence_rate            network below converge_px at the end, held-out tasks in range
  dq_step_error_rms/max_rad   dq_net,k - dq_teacher,k over the first 60 iterations, each law
                              in its own closed loop from the same start (Fig. 10); per joint
                              (dq_step_error_by_joint): RMS, median |.|, and the fraction
                              within the chapter's 4e-6 rad
  dq_label_error_rms/max_rad  network vs the teacher evaluated at the network's own states
  joint_traj_diff_median_rad  median over tasks of max_{k<60, joint} |q_net,k - q_teacher,k|
  step_time_*_us              median law step (one sample); batch_* per sample, batch of 1000
"""

import argparse
import dataclasses
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from common.paths import PROJECT_ROOT
from controllers.ibvs import ibvs_twist
from controllers.rives import RivesMemory
from experiments.cli import add_batch
from experiments.training.patterns import (
    TaskRanges,
    make_teacher,
    run_jobs,
    sample_task,
    task_rng,
)
from experiments.training.train import EVAL_STREAM  # training never draws from this stream
from simulation.kinematic_loop import rollout
from simulation.scenario import Scenario, load_scenario
from vision.camera import interaction_matrix

EVAL_RANGES = TaskRanges()  # fixed held-out ranges (the case-study family, default.yaml's)
ITERATIONS = 60  # the chapter's window for Figs. 10 and 14
CHAPTER_STEP_ERROR_RAD = 4e-6  # Fig. 10: "within the range of 4e-6 for specific joint angles"


@dataclass
class EvalJob:
    checkpoint: str
    base: Scenario
    teacher: str
    ranges: TaskRanges
    seed: int
    index: int
    steps: int
    displacement_scale: float = 1.0
    case_study: bool = False  # run the base scenario's own task instead of a random one


_LAWS: dict = {}


def _ann_law(path: str, task, kin):
    from controllers.ann.checkpoint import load_checkpoint
    from controllers.ann.controller import make_ann_law

    if path not in _LAWS:
        _LAWS[path] = load_checkpoint(path)
    model, meta = _LAWS[path]
    return make_ann_law(model, meta, task.camera, kin, task.period_s, task.num_points,
                        num_threads=1)


def eval_job(job: EvalJob) -> dict:
    """Teacher and network from the same start; per-frame arrays of both."""
    from experiments.training.patterns import FrameRecorder, _kinematics
    from simulation.build import resolve_task
    from simulation.kinematic_loop import rollout

    kin = _kinematics()
    if job.case_study:
        task = resolve_task(job.base, kin)
    else:
        task, _ = sample_task(job.base, job.ranges, task_rng(job.seed, EVAL_STREAM, job.index),
                              kin, job.displacement_scale)
    teacher = make_teacher(job.base, job.teacher, task, kin)
    rt = rollout(task, teacher, kin, steps=job.steps)
    law = _ann_law(job.checkpoint, task, kin)
    rec = FrameRecorder(task.camera, task.period_s,
                        teacher=make_teacher(job.base, job.teacher, task, kin))
    rn = rollout(task, law, kin, steps=job.steps, on_frame=rec)
    from controllers.base import DIAG_INDEX

    lab = rec.arrays(task.num_points)
    n = min(len(lab["dq"]), len(rn.dq))
    return {
        "index": job.index, "scale": job.displacement_scale,
        "q_net": rn.q, "q_teacher": rt.q, "dq_net": rn.dq, "dq_teacher": rt.dq,
        "err_net": rn.feature_error_px(), "err_teacher": rt.feature_error_px(),
        "pose_net": rn.pose_error, "pose_teacher": rt.pose_error,
        "uv_net": rn.uv if job.case_study else None,
        "uv_teacher": rt.uv if job.case_study else None,
        "uv_desired": task.uv_desired, "camera": task.camera,
        "status_net": rn.status, "status_teacher": rt.status,
        "phase_teacher": rt.diagnostics[:, DIAG_INDEX["phase"]],
        "label_err": rn.dq[:n][lab["frame"][:n] < ITERATIONS] - lab["dq"][:n][lab["frame"][:n]
                                                                              < ITERATIONS],
        "ood_max": float(np.max(rn.diagnostics[:, DIAG_INDEX["ood_score"]])),
        "converge_px": task.converge_px,
    }


def converged(err: np.ndarray, status: str, px: float) -> bool:
    return status not in ("target_lost", "nonfinite") and len(err) > 0 and err[-1] < px


def summarize_tasks(results: list[dict]) -> dict:
    """Convergence and tracking metrics over a list of eval_job results."""
    conv_n = [converged(r["err_net"], r["status_net"], r["converge_px"]) for r in results]
    conv_t = [converged(r["err_teacher"], r["status_teacher"], r["converge_px"]) for r in results]
    step_err, traj = [], []
    for r in results:
        n = min(ITERATIONS, len(r["dq_net"]), len(r["dq_teacher"]))
        step_err.append(r["dq_net"][:n] - r["dq_teacher"][:n])
        traj.append(float(np.max(np.abs(r["q_net"][:n] - r["q_teacher"][:n]))))
    E = np.concatenate(step_err)
    L = np.concatenate([r["label_err"] for r in results])
    A = np.abs(E)
    return {
        "tasks": len(results),
        "convergence_rate": float(np.mean(conv_n)),
        "teacher_convergence_rate": float(np.mean(conv_t)),
        "dq_step_error_rms_rad": float(np.sqrt(np.mean(E**2))),
        "dq_step_error_max_rad": float(np.max(A)),
        "dq_step_error_median_abs_rad": float(np.median(A)),
        # The chapter's Fig. 10 claim is per joint: "within 4e-6 for specific joint angles".
        "dq_step_error_by_joint": {
            "rms_rad": np.sqrt(np.mean(E**2, axis=0)).tolist(),
            "median_abs_rad": np.median(A, axis=0).tolist(),
            "within_chapter_fraction": np.mean(A <= CHAPTER_STEP_ERROR_RAD, axis=0).tolist(),
        },
        "dq_step_error_within_chapter_fraction": float(np.mean(A <= CHAPTER_STEP_ERROR_RAD)),
        "dq_label_error_rms_rad": float(np.sqrt(np.mean(L**2))) if len(L) else None,
        "dq_label_error_max_rad": float(np.max(np.abs(L))) if len(L) else None,
        "joint_traj_diff_median_rad": float(np.median(traj)),
        "joint_traj_diff_max_rad": float(np.max(traj)),
        "final_error_px_median": float(np.median([r["err_net"][-1] for r in results])),
        "ood_max": float(np.max([r["ood_max"] for r in results])),
    }


# ----------------------------------------------------------------------------- timing
def _median_us(fn, repeats: int, inner: int = 1) -> float:
    fn()
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(inner):
            fn()
        ts.append((time.perf_counter() - t0) / inner)
    return float(np.median(ts) * 1e6)


def _paired_us(fa, fb, repeats: int, inner: int = 20) -> tuple[float, float, float]:
    """Medians (us of process CPU time) of fa and fb timed in alternation, and the median of
    their per-repeat ratio a/b (alternation puts both under the same machine load, CPU time
    leaves out the time other processes hold the core)."""
    fa(), fb()
    ta, tb = [], []
    for _ in range(repeats):
        for f, ts in ((fa, ta), (fb, tb)):
            t0 = time.process_time()
            for _ in range(inner):
                f()
            ts.append((time.process_time() - t0) / inner)
    a, b = np.array(ta), np.array(tb)
    return float(np.median(a) * 1e6), float(np.median(b) * 1e6), float(np.median(a / b))


def step_times_by_phase(ann, teacher, task, kin, repeats: int = 30,
                        frames_per_phase: int = 5) -> dict:
    """The network's and its teacher's full law step on the same frames of a teacher rollout
    of `task`, grouped by the teacher's phase (RIVES 1 rotation, 2 translation, 3 IBVS;
    "ibvs" for IBVS): per phase, medians (us) and the median ratio network / teacher."""
    frames, prev = [], [teacher.initial_memory()]

    def record(k, o, c):
        frames.append((o, prev[0]))
        prev[0] = c.memory

    rollout(task, teacher, kin, steps=250, on_frame=record)
    groups: dict[str, list] = {}
    for o, m in frames:
        key = str(int(round(RivesMemory(m).phase))) if teacher.name == "rives" else "ibvs"
        groups.setdefault(key, []).append((o, m))
    out = {}
    for key, fr in sorted(groups.items()):
        pick = [fr[i] for i in np.linspace(0, len(fr) - 1, min(frames_per_phase, len(fr)),
                                           dtype=int)]
        res = [_paired_us(lambda o=o, m=m: ann.command(o, m),
                          lambda o=o, m=m: teacher.command(o, m),
                          max(3, repeats // len(pick))) for o, m in pick]
        out[key] = {"frames": len(fr), "ann_us": float(np.median([r[0] for r in res])),
                    "teacher_us": float(np.median([r[1] for r in res])),
                    "ratio": float(np.median([r[2] for r in res]))}
    return out


def analytic_core(o, kin, camera, gain: float) -> np.ndarray:
    """The analytic map the network replaces, for one observation: IBVS's own twist (Eq. 34,
    controllers.ibvs.ibvs_twist: L^+ of the interaction matrix) and J_C(q)^-1 (rad/s)."""
    V, _ = ibvs_twist(o.uv, o.uv_desired, o.Z, o.Z, camera, gain)
    return np.linalg.solve(kin.J_C(o.q), V)


def analytic_batch(obs_b, kin, camera, gain: float) -> np.ndarray:
    """analytic_core over a batch (B, 6): stacked Jacobians and interaction matrices, one
    batched pinv and solve (the plant Jacobians have no batch API)."""
    J = np.stack([kin.J_C(o.q) for o in obs_b])
    L = np.stack([interaction_matrix(o.uv, o.Z, camera) for o in obs_b])
    e = np.stack([(o.uv - o.uv_desired).reshape(-1) for o in obs_b])
    V = -gain * np.einsum("bij,bj->bi", np.linalg.pinv(L), e)
    return np.linalg.solve(J, V[..., None])[..., 0]


def time_laws(checkpoint: str, base: Scenario, teacher_name: str, batch: int = 1000,
              repeats: int = 30) -> dict:
    """Median step times (us): the full law step of the network, its teacher and IBVS (one
    sample, and per phase: step_times_by_phase), and the core (the networks vs J_C + pinv(L)
    + solve), one sample and per sample in a batch of `batch` states of the base scenario."""
    import torch

    from controllers.ann.checkpoint import load_checkpoint
    from controllers.ann.controller import make_ann_law
    from models.kinematics import PumaKinematics
    from simulation.build import resolve_task

    torch.set_num_threads(1)
    kin = PumaKinematics()
    task = resolve_task(base, kin)
    cam = task.camera
    teacher = make_teacher(base, teacher_name, task, kin)
    ibvs = make_teacher(base, "ibvs", task, kin)
    model, meta = load_checkpoint(checkpoint)
    ann = make_ann_law(model, meta, cam, kin, task.period_s, task.num_points)
    gain = float(meta.get("teacher_params", {}).get("gain", base.controller.ibvs.gain))
    obs_list = []
    rollout(task, teacher, kin, steps=60, on_frame=lambda k, o, c: obs_list.append(o))
    obs = obs_list[10]
    rng = np.random.default_rng(0)  # a batch: the recorded frames, repeated with jittered q
    obs_b = [dataclasses.replace(obs_list[i], q=obs_list[i].q + rng.normal(0, 1e-3, 6))
             for i in rng.integers(0, len(obs_list), batch)]
    mem, amem = teacher.initial_memory(), ann.initial_memory()
    out = {
        "step_time_ann_us": _median_us(lambda: ann.command(obs, amem), repeats, 20),
        "step_time_teacher_us": _median_us(lambda: teacher.command(obs, mem), repeats, 20),
        "step_time_ibvs_us": _median_us(lambda: ibvs.command(obs, np.zeros(0)), repeats, 20),
        "step_time_by_phase": step_times_by_phase(ann, teacher, task, kin, repeats),
    }
    cores = _factored_cores if meta["form"] == "factored" else _direct_cores
    core_one, core_batch = cores(ann, model, cam, gain, task.period_s, obs, obs_b)
    out["core_time_ann_us"] = _median_us(core_one, repeats, 20)
    out["core_time_analytic_us"] = _median_us(
        lambda: analytic_core(obs, kin, cam, gain), repeats, 20)
    reps = max(5, repeats // 3)
    out["batch_step_time_ann_us"] = _median_us(core_batch, reps) / batch
    out["batch_step_time_teacher_us"] = _median_us(
        lambda: analytic_batch(obs_b, kin, cam, gain), reps) / batch
    out["batch_step_time_teacher_loop_us"] = _median_us(
        lambda: [teacher.command(o, mem) for o in obs_b], 3) / batch
    out["batch_size"] = batch
    return out


def _direct_cores(ann, model, cam, gain: float, period_s: float, obs, obs_b):
    """(one-sample core, batch core) of an AnnLaw (direct / structured): one forward pass."""
    s = cam.to_normalized(obs.uv).reshape(1, -1)
    sd = cam.to_normalized(obs.uv_desired).reshape(1, -1)
    x1 = ann.inputs(obs.qdot_prev * period_s, s, sd, obs.q)
    S = np.stack([cam.to_normalized(o.uv).reshape(-1) for o in obs_b])
    Sd = np.repeat(sd, len(obs_b), axis=0)
    X = ann.inputs(np.stack([o.qdot_prev * period_s for o in obs_b]), S, Sd,
                   np.stack([o.q for o in obs_b]))
    return (lambda: ann.predict_dq(x1, s - sd)), (lambda: ann.predict_dq(X, S - Sd))


def _factored_cores(ann, model, cam, gain: float, period_s: float, obs, obs_b):
    """(one-sample core, batch core) of a FactoredAnnLaw: the joint and image gain networks
    and their products (the IBVS path); one sample through the law's numpy forward pass."""
    from controllers.ann.factored import image_inputs, joint_inputs

    def core(o_list):
        xy = np.stack([cam.to_normalized(o.uv) for o in o_list])
        xyd = np.stack([cam.to_normalized(o.uv_desired) for o in o_list])
        x = image_inputs(xy, np.stack([o.Z for o in o_list]), np.stack([o.visible
                                                                        for o in o_list]))
        V = -gain * np.einsum("bij,bj->bi", model.gain("image", x),
                             (xy - xyd).reshape(len(o_list), -1))
        Mj = model.gain("joint", joint_inputs(np.stack([o.q for o in o_list])))
        return np.einsum("bij,bj->bi", Mj, V)

    def core_one(o):
        xy, xyd = cam.to_normalized(o.uv), cam.to_normalized(o.uv_desired)
        x = image_inputs(xy[None], o.Z[None], o.visible[None])[0]
        V = -gain * ann._gain["image"](x) @ (xy - xyd).reshape(-1)
        return ann._gain["joint"](joint_inputs(o.q)[0]) @ V

    np.testing.assert_allclose(core_one(obs), core([obs])[0], rtol=1e-4, atol=1e-9)
    return (lambda: core_one(obs)), (lambda: core(obs_b))


# ----------------------------------------------------------------------------- main
def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="run.py compare", description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", default=str(PROJECT_ROOT / "controllers/ann/default.pt"))
    p.add_argument("--tasks", type=int, default=50, help="held-out tasks inside the range")
    p.add_argument("--sweep-tasks", type=int, default=20, help="tasks per displacement scale")
    p.add_argument("--scales", type=float, nargs="+", default=[0.5, 1.0, 1.5, 2.0, 3.0],
                   help="displacement scales (1 = the training range)")
    p.add_argument("--steps", type=int, default=250, help="frames per rollout")
    p.add_argument("--forms", nargs="*", default=None,
                   help="checkpoints of other output forms to compare (default: "
                   "ann_direct.pt / ann_structured.pt beside the checkpoint's training out)")
    add_batch(p, workers=2)  # --workers, --backend, --address (experiments.parallel)
    p.add_argument("--seed", type=int, default=12345, help="evaluation seed")
    p.add_argument("--out", default="out/compare")
    p.add_argument("--no-drake", action="store_true", help="skip the Drake-loop case study")
    p.add_argument("--ranges", choices=("fixed", "checkpoint"), default="fixed",
                   help="held-out task ranges: fixed (EVAL_RANGES, default) or the "
                   "checkpoint's training ranges")
    p.add_argument("--quiet", action="store_true")
    return p


def main(argv: list[str]) -> int:
    args = parser().parse_args(argv)
    if not 0 <= args.seed < 2**32:  # task_rng's words: a larger seed could draw training's tasks
        print(f"error: --seed must be in [0, 2^32), got {args.seed}", file=sys.stderr)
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
    used = training_streams(cfg) | set(prov.get("train_tasks", {}).get("streams", []))
    if EVAL_STREAM in used:
        print(f"error: {args.checkpoint} was trained on stream {EVAL_STREAM}, the held-out "
              f"stream", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    progress = not args.quiet
    ck = str(Path(args.checkpoint).resolve())

    def jobs_for(path, scale, n, offset=0):
        return [EvalJob(path, base, teacher, ranges, args.seed, offset + i, args.steps, scale)
                for i in range(n)]

    t0 = time.perf_counter()
    case = run_jobs([EvalJob(ck, base, teacher, ranges, args.seed, -1, args.steps, 1.0, True)],
                    1, "case study", False, eval_job)[0]
    main_res = run_jobs(jobs_for(ck, 1.0, args.tasks), args.workers, "held-out tasks",
                        progress, eval_job)
    summary = summarize_tasks(main_res)
    sweep = {}
    for sc in args.scales:
        res = main_res[: args.sweep_tasks] if sc == 1.0 else run_jobs(
            jobs_for(ck, sc, args.sweep_tasks, offset=int(1000 * sc)), args.workers,
            f"scale {sc}", progress, eval_job)
        sweep[sc] = {k: v for k, v in summarize_tasks(res).items()
                     if k in ("tasks", "convergence_rate", "teacher_convergence_rate",
                              "final_error_px_median", "ood_max")}
    forms = {}
    form_paths = args.forms
    if form_paths is None:
        d = Path(prov.get("out_dir", "")) if prov.get("out_dir") else None
        cands = [Path(args.checkpoint).parent / f"ann_{f}.pt" for f in ("structured", "direct")]
        if d is not None:
            cands += [d / f"ann_{f}.pt" for f in ("structured", "direct")]
        form_paths = [str(p) for p in cands if p.is_file()]
    for fp in dict.fromkeys(form_paths):
        try:
            _, fmeta = load_checkpoint(fp)
        except CheckpointError as e:
            print(f"warning: skipping {fp}: {e}", file=sys.stderr)
            continue
        f = fmeta["form"]
        if f in forms:
            continue
        res = run_jobs(jobs_for(str(Path(fp).resolve()), 1.0, args.tasks), args.workers,
                       f"form {f}", progress, eval_job)
        forms[f] = {"checkpoint": fp, **summarize_tasks(res),
                    "val_loss": fmeta.get("metrics", {}).get("val_loss"),
                    "val_dq_rmse_rad": fmeta.get("metrics", {}).get("val_dq_rmse_rad")}
    eval_time = time.perf_counter() - t0
    timing = time_laws(args.checkpoint, base, teacher)
    drake = {} if args.no_drake else drake_case_study(args.checkpoint, base, teacher)
    metrics = {
        "checkpoint": args.checkpoint, "teacher": teacher, "form": meta["form"],
        "input_layout": meta["input_layout"],
        **summary,
        "checkpoint_train_time_s": prov.get("train_time_s"),
        "checkpoint_generation_time_s": prov.get("generation_time_s"),
        "checkpoint_pipeline_time_s": (prov.get("train_time_s") or 0)
        + (prov.get("generation_time_s") or 0),
        "checkpoint_created": prov.get("created"),
        "evaluation_ranges": dataclasses.asdict(ranges),
        "evaluation_ranges_source": args.ranges,
        "training_streams": sorted(used),
        "val_loss": meta.get("metrics", {}).get("val_loss"),
        **timing,
        "case_study": summarize_tasks([case]),
        "displacement_sweep": {str(k): v for k, v in sweep.items()},
        "forms": forms,
        "drake_case_study": drake,
        "chapter_target_dq_rad": 4e-6,
        "evaluation_seed": args.seed, "evaluation_stream": EVAL_STREAM,
        "evaluation_time_s": eval_time,
    }
    atomic_write_json(out / "compare.json", metrics)
    from experiments.report_ann import write_compare_figures

    write_compare_figures(out, case, main_res, sweep, teacher)
    print(format_compare(metrics))
    print(f"outputs             {out}/")
    return 0


def training_streams(cfg: dict) -> set[int]:
    """The seed streams a training config draws its tasks from (teacher, DART, DAgger)."""
    forms = cfg.get("forms", ["structured"])
    streams = {0, 1}
    for fi in range(len(forms)):
        for r in range(1, int(cfg.get("dagger_rounds", 0)) + 1):
            streams.add(100 * (fi + 1) + r)
    return streams


def drake_case_study(checkpoint: str, base: Scenario, teacher: str) -> dict:
    """The case study in the Drake loop (dynamics, torque control) with the net and teacher."""
    from controllers.ann.controller import AnnLaw
    from models.kinematics import PumaKinematics
    from simulation.build import resolve_task
    from simulation.simulate import simulate_task

    kin = PumaKinematics()
    task = resolve_task(base, kin)
    out = {}
    laws = {"ann": AnnLaw.from_checkpoint(checkpoint, task.camera, kin, task.period_s,
                                          task.num_points),
            teacher: make_teacher(base, teacher, task, kin)}
    for name, law in laws.items():
        r = simulate_task(task, law, kinematics=kin)
        m = r.metrics
        out[name] = {k: m[k] for k in ("status", "converged", "final_feature_error_px",
                                       "time_to_converge_s", "iterations", "faults",
                                       "wall_time_s", "real_time_factor")}
    return out


def format_compare(m: dict) -> str:
    def f(x, fmt=".3g"):
        return "n/a" if x is None else format(x, fmt)

    lines = [
        f"network vs teacher  {m['form']} network, teacher {m['teacher']}, "
        f"{m['tasks']} held-out tasks",
        f"convergence (<1px)  network {100 * m['convergence_rate']:.0f}%, teacher "
        f"{100 * m['teacher_convergence_rate']:.0f}% (in the training range)",
        f"dq step error       RMS {f(m['dq_step_error_rms_rad'])} rad, max "
        f"{f(m['dq_step_error_max_rad'])} rad over {ITERATIONS} iterations (chapter: 4e-6)",
        "dq step error/joint median |diff| " + " ".join(
            f"{f(v)}" for v in m["dq_step_error_by_joint"]["median_abs_rad"]) + " rad (q1..q6); "
        "within 4e-6: " + " ".join(
            f"{100 * v:.0f}%" for v in m["dq_step_error_by_joint"]["within_chapter_fraction"]),
        f"dq label error      RMS {f(m['dq_label_error_rms_rad'])} rad, max "
        f"{f(m['dq_label_error_max_rad'])} rad (teacher at the network's states)",
        f"joint trajectories  median task max |q_net - q_teacher| "
        f"{f(m['joint_traj_diff_median_rad'])} rad (target 1e-3)",
        f"checkpoint's run    pattern generation "
        f"{f(m['checkpoint_generation_time_s'], '.1f')} s + training "
        f"{f(m['checkpoint_train_time_s'], '.1f')} s (recorded when the checkpoint was made, "
        f"{m.get('checkpoint_created')}; not re-measured here)",
        f"step time (1)       network {m['step_time_ann_us']:.0f} us, teacher "
        f"{m['step_time_teacher_us']:.0f} us (cores: forward {m['core_time_ann_us']:.0f} us, "
        f"J_C + pinv + solve {m['core_time_analytic_us']:.0f} us)",
        f"step time (batch)   network {m['batch_step_time_ann_us']:.2f} us/sample, analytic "
        f"{m['batch_step_time_teacher_us']:.1f} us/sample (batch {m['batch_size']})",
    ]
    if m.get("step_time_by_phase"):
        lines.append("step time by phase  " + ", ".join(
            f"{k}: {v['ann_us']:.0f} vs {v['teacher_us']:.0f} us ({v['ratio']:.2f}x)"
            for k, v in m["step_time_by_phase"].items()) + " (network vs teacher, CPU time)")
    for sc, v in m["displacement_sweep"].items():
        lines.append(f"displacement x{sc:<5} network {100 * v['convergence_rate']:.0f}%, "
                     f"teacher {100 * v['teacher_convergence_rate']:.0f}%")
    for form, v in m["forms"].items():
        lines.append(f"form {form:14s} conv {100 * v['convergence_rate']:.0f}%, dq RMS "
                     f"{f(v['dq_step_error_rms_rad'])} max {f(v['dq_step_error_max_rad'])}, "
                     f"traj median {f(v['joint_traj_diff_median_rad'])} rad")
    for name, v in m["drake_case_study"].items():
        lines.append(f"Drake loop {name:8s} {v['status']}, final "
                     f"{v['final_feature_error_px']:.3g} px, faults "
                     f"{', '.join(sorted(v['faults'])) or 'none'}")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
