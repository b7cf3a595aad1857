#!/usr/bin/env python3
"""Per-step compute time: the network vs the analytic law (one sample and a batch of 1000).

    python benchmarks/ann_step.py [--checkpoint controllers/ann/default.pt] [--repeats 30]

Medians of repeated timings (us). The analytic core is J_C from the plant + pinv of the
16 x 6 interaction matrix + a 6 x 6 solve; the network core is one forward pass. The full law
steps include input assembly, limit shaping and diagnostics. `step_time_by_phase` times the
network's and the teacher's full step in alternation on the same frames of a teacher rollout,
per teacher phase, in process CPU time, and gives the median ratio network / teacher (the
figure to read on a shared machine).
"""

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
os.environ.setdefault("MPLBACKEND", "Agg")

from controllers.ibvs import ibvs_twist  # noqa: E402
from controllers.rives import RivesMemory  # noqa: E402
from experiments.training.patterns import make_teacher  # noqa: E402
from simulation.kinematic_loop import rollout  # noqa: E402
from simulation.scenario import Scenario  # noqa: E402
from vision.camera import interaction_matrix  # noqa: E402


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
        key = str(int(round(RivesMemory(m).phase))) if teacher.name == "rives" else teacher.name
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
    + solve), one sample and per sample in a batch of `batch` states of the base scenario;
    the cores only for a checkpoint with an image network (IBVS and RIVES teachers)."""
    import torch

    from controllers.ann.law import AnnLaw
    from models.kinematics import PumaKinematics
    from simulation.build import resolve_task

    torch.set_num_threads(1)
    kin = PumaKinematics()
    task = resolve_task(base, kin)
    cam = task.camera
    teacher = make_teacher(base, teacher_name, task, kin)
    ibvs = make_teacher(base, "ibvs", task, kin)
    ann = AnnLaw.from_checkpoint(checkpoint, cam, kin, task.period_s, task.num_points,
                                 newton_steps=base.controller.ann.newton_steps,
                                 teacher_law=teacher)  # pbvs, ibvs2half, partitioned: its twist
    model, gain = ann.model, ann.gain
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
    out["newton_steps"] = ann.newton_steps
    out["batch_size"] = batch
    if "image" not in ann.gains:  # the cores time the IBVS path (image and joint networks)
        return out
    core_one, core_batch = network_cores(ann, model, cam, gain, obs, obs_b)
    alone_one, alone_batch = network_cores(ann, model, cam, gain, obs, obs_b, newton_steps=0)
    out["core_time_ann_us"] = _median_us(core_one, repeats, 20)
    out["core_time_ann_alone_us"] = _median_us(alone_one, repeats, 20)
    out["core_time_analytic_us"] = _median_us(
        lambda: analytic_core(obs, kin, cam, gain), repeats, 20)
    reps = max(5, repeats // 3)
    out["batch_step_time_ann_us"] = _median_us(core_batch, reps) / batch
    out["batch_step_time_ann_alone_us"] = _median_us(alone_batch, reps) / batch
    out["batch_step_time_teacher_us"] = _median_us(
        lambda: analytic_batch(obs_b, kin, cam, gain), reps) / batch
    out["batch_step_time_teacher_loop_us"] = _median_us(
        lambda: [teacher.command(o, mem) for o in obs_b], 3) / batch
    return out


def network_cores(ann, model, cam, gain: float, obs, obs_b, newton_steps: int | None = None):
    """(one-sample core, batch core) of an AnnLaw: the joint and image gain networks and their
    products (the IBVS path), as the law forms them: the wrist roll factor G(q6)^-1
    (the law's WristRollMap) for a joint network on q2..q5, then `newton_steps` refinements with the
    forward J_C (default: the law's; 0: the network alone). One sample through the law's numpy
    forward passes (ann.gains), a batch through torch (model.gain)."""
    from controllers.ann.inputs import image_inputs, joint_inputs

    steps = ann.newton_steps if newton_steps is None else newton_steps
    roll = ann.roll_analytic

    def core(o_list):
        xy = np.stack([cam.to_normalized(o.uv) for o in o_list])
        xyd = np.stack([cam.to_normalized(o.uv_desired) for o in o_list])
        x = image_inputs(xy, np.stack([o.Z for o in o_list]), np.stack([o.visible
                                                                        for o in o_list]))
        V = -gain * np.einsum("bij,bj->bi", model.gain("image", x),
                             (xy - xyd).reshape(len(o_list), -1))
        q = np.stack([o.q for o in o_list])
        M = model.gain("joint", joint_inputs(q, roll))
        if roll:
            M = M @ np.stack([ann._roll(qi[5]) for qi in q])
        qdot = np.einsum("bij,bj->bi", M, V)
        if steps:
            J = np.stack([ann.kin.J_C(qi) for qi in q])  # the plant has no batch Jacobian
            for _ in range(steps):
                qdot = qdot + np.einsum("bij,bj->bi", M,
                                        V - np.einsum("bij,bj->bi", J, qdot))
        return qdot

    def core_one(o):
        xy, xyd = cam.to_normalized(o.uv), cam.to_normalized(o.uv_desired)
        x = image_inputs(xy[None], o.Z[None], o.visible[None])[0]
        V = -gain * ann.gains["image"](x) @ (xy - xyd).reshape(-1)
        M = ann.gains["joint"](joint_inputs(o.q[None], roll)[0])
        if roll:
            M = M @ ann._roll(o.q[5])
        qdot = M @ V
        for _ in range(steps):
            qdot = qdot + M @ (V - ann.kin.J_C(o.q) @ qdot)
        return qdot

    one, batch = core_one(obs), core([obs])[0]  # the two paths time the same map
    if not np.allclose(one, batch, rtol=1e-4, atol=1e-9):
        raise RuntimeError(f"network_cores: numpy and torch paths differ: {one} vs {batch}")
    return (lambda: core_one(obs)), (lambda: core(obs_b))


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    root = Path(__file__).resolve().parent.parent
    p.add_argument("--checkpoint", default=str(root / "controllers/ann/default.pt"))
    p.add_argument("--repeats", type=int, default=30)
    p.add_argument("--batch", type=int, default=1000)
    args = p.parse_args()
    from controllers.ann.checkpoint import load_checkpoint
    from simulation.scenario import load_scenario

    _, meta = load_checkpoint(args.checkpoint)
    base = load_scenario(meta["provenance"]["config"]["scenario"])
    t = time_laws(args.checkpoint, base, meta["teacher"], args.batch, args.repeats)
    t["load_average"] = os.getloadavg()
    print(json.dumps(t, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
