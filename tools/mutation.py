"""Mutation testing with mutmut 3, one package at a time, each with its own fast tests.

    python tools/mutation.py                            # `make mutation`: all five packages
    python tools/mutation.py vision --jobs 1            # one package, one worker
    python tools/mutation.py simulation --seed 0 1 2    # three samples in one run
    python tools/mutation.py kernels --seed 9 --sample 120   # the @njit kernels (not a default)

mutmut 3 mutates a copy of the tree (`mutants/`) and reads its configuration from
pyproject.toml, which has room for one configuration only; this script gives each package its
own: it copies the project into out/mutation/<package>/, appends a [tool.mutmut] section
(what to mutate, which tests run) to the copy's pyproject.toml, runs `mutmut run` there under
`nice` (`python -m mutmut`, not the venv's `mutmut` script, whose shebang may name another
venv's interpreter), and writes out/mutation/<package>.json (counts and every mutant's status)
and the diffs of the survivors to out/mutation/<package>_survivors.txt (with several seeds,
<package>_seed<S>.json and <package>_seed<S>_survivors.txt per sample). Nothing in the work
tree changes. mutmut maps every test to the functions it calls and runs, per mutant, only the
selected tests that reach the mutated function.

String mutations (mutmut's string.* types: XX-wrapping, case changes) are disabled: in these
packages the strings are error messages, port names and names of enum members; a test
pinning every message would be a test of spelling. All other mutation types (operators,
comparisons, numbers, names, keywords, arguments, assignments, lambdas, ...) are on.

Sampling: with --sample N (default 200) a seeded random sample of N of the package's mutants
is run (all of them with --sample 0). The kill rate of the sample estimates the package's,
with a 95 % Wilson interval in the report; the sample is the same on every run of the same
code (random.Random(seed) over the sorted mutant names). A package may leave modules out
(only_mutate / do_not_mutate) and functions out of the sample (skip_functions: figure
drawing, the Ray glue); docs/mutation.md says which and why.

Kill rate = (killed + timeout) / (run - skipped); "no tests" (no selected test reaches the
function) and "survived" count against it. Not run by CI: it takes tens of minutes.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import math
import os
import random
import re
import shutil
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "out" / "mutation"

PACKAGES: dict[str, dict] = {
    "vision": {
        "source_paths": ["vision/"],
        "only_mutate": [],
        "tests": ["tests/test_vision_calibration.py", "tests/test_vision_camera.py",
                  "tests/test_vision_contracts.py", "tests/test_vision_epipolar.py",
                  "tests/test_vision_scenes.py", "tests/test_vision_transforms.py",
                  "tests/test_epipolar_estimator.py", "tests/test_feature_projector.py",
                  "tests/test_mark_detection.py", "tests/test_speed_kernels.py",
                  "tests/test_fuzz.py", "tests/test_vision_normalization.py",
                  "tests/test_vision_mark_geometry.py", "tests/test_vision_interaction.py",
                  "tests/test_vision_camera_edges.py", "tests/test_vision_fundamental.py",
                  "tests/test_vision_epipolar_edges.py", "tests/test_vision_rotations.py",
                  "tests/test_vision_observation.py", "tests/test_vision_calibration_edges.py",
                  "tests/test_pose_estimation.py", "tests/test_homography.py",
                  "tests/test_sensing_path.py", "tests/test_fault_wiring.py",
                  "tests/test_mark_roi.py", "tests/test_rendered_camera.py",
                  "tests/test_mark_kernels.py", "tests/test_vision_kernels.py",
                  "tests/test_mut_seed5_vision.py",
                  "tests/test_mut_seed6_vision.py", "tests/test_mut_seed10_kernels.py"],
    },
    "laws": {
        "source_paths": ["controllers/"],
        "only_mutate": ["controllers/ibvs.py", "controllers/rives.py",
                        "controllers/epipolar_task.py", "controllers/joint_mapping.py",
                        "controllers/base.py", "controllers/pbvs.py",
                        "controllers/ibvs2half.py", "controllers/partitioned.py",
                        "controllers/gain_schedule.py"],
        "tests": ["tests/test_controller_system.py", "tests/test_rives.py",
                  "tests/test_joint_mapping.py", "tests/test_law_contracts.py",
                  "tests/test_leaf_systems.py", "tests/test_speed_kernels.py",
                  "tests/test_law_ibvs.py", "tests/test_law_rives.py", "tests/test_ann_kernels.py",
                  "tests/test_law_pbvs.py", "tests/test_law_ibvs2half.py",
                  "tests/test_law_partitioned.py", "tests/test_gain_schedule.py",
                  "tests/test_large_rotation_laws.py", "tests/test_law_inputs.py",
                  "tests/test_mut_seed5_laws.py", "tests/test_lean_loop.py",
                  "tests/test_mut_laws_seed6.py",
                  "tests/test_mut_seed6_laws.py", "tests/test_mut_seed7_laws.py",
                  "tests/test_mut_seed9_kernels.py"],
    },
    "diagrams": {
        "source_paths": ["diagrams/"],
        "only_mutate": [],
        "tests": ["tests/test_leaf_systems.py", "tests/test_feature_projector.py",
                  "tests/test_epipolar_estimator.py", "tests/test_rendered_camera.py",
                  "tests/test_speed_kernels.py", "tests/test_diagram_ports.py",
                  "tests/test_sensing_path.py", "tests/test_fault_wiring.py",
                  "tests/test_mut_seed5_diagrams.py", "tests/test_leaf_depth_source.py",
                  "tests/test_lean_loop.py",
                  "tests/test_mut_seed6_diagrams.py"],
    },
    # simulation/ without the three modules whose behaviour is a process or a picture, not a
    # value (docs/mutation.md): x_display.py (Xvfb's process handling, tested by killing
    # processes), render_camera.py (GL/VTK scene setup, tested by rendering: seconds a test)
    # and visualization.py (Meshcat's dressing: colours and frustum lines).
    "simulation": {
        "source_paths": ["simulation/"],
        "only_mutate": ["simulation/build.py", "simulation/calibration.py",
                        "simulation/kinematic_loop.py", "simulation/metrics.py",
                        "simulation/preflight.py", "simulation/scenario.py",
                        "simulation/servo.py", "simulation/simulate.py", "simulation/task.py",
                        "simulation/log_bundle.py"],
        # not test_fault_matrix.py (every law x every rendered image fault: 25 s of GL
        # rendering) nor the subprocess-heavy test_cli_flags.py: each mutant of scenario.py
        # reaches nearly every test, so the list is kept to tests of a second or two
        "tests": ["tests/test_mut_scenario_bounds.py", "tests/test_mut_build_wiring.py",
                  "tests/test_loopback_hosts.py",
                  "tests/test_mut_run_summary.py", "tests/test_mut_observe.py",
                  "tests/test_mut_calibration_rig.py", "tests/test_scenarios.py",
                  "tests/test_bad_input.py", "tests/test_fault_wiring.py",
                  "tests/test_faults.py", "tests/test_sensing_path.py",
                  "tests/test_servo_loop.py", "tests/test_metrics_io.py", "tests/test_seeds.py",
                  "tests/test_calibrate.py", "tests/test_study_calibrate.py",
                  "tests/test_law_inputs.py", "tests/test_rives.py", "tests/test_ann_law.py",
                  "tests/test_new_law_registry.py", "tests/test_large_rotation_laws.py",
                  "tests/test_ann_scenario_params.py", "tests/test_gain_schedule.py",
                  "tests/test_versus.py", "tests/test_loop_logging.py",
                  "tests/test_mut_simulation_seed4.py", "tests/test_rendered_metrics.py",
                  "tests/test_scenarios_case_study_task.py", "tests/test_lean_loop.py",
                  "tests/test_mut_simulation_seed7.py",
                  "tests/test_mut_seed7_simulation.py", "tests/test_mut_seed8_simulation.py",
                  # one test of a file in experiments' list (53 s in all): it kills seed 8's
                  # build.make_law 130 (the checkpoint's teacher's depth check)
                  "tests/test_ann_teachers.py::test_a_2half_taught_network_is_refused_the_"
                  "desired_depths_as_its_teacher_is"],
        "deselect": "not ray",
    },
    # experiments/ without what is a process, a Ray cluster or a picture (docs/mutation.md):
    # parent_death.py (prctl; tested by SIGKILLing a driver), ann_singularity.py (a research
    # script of multi-minute Drake runs), report_camera.py (the rendered camera's replay
    # figures and GIF), and, by pattern, the figure functions and the Ray glue of parallel.py
    # (the Ray tests start a Ray of their own: tens of seconds, and two runs collide).
    # A figure script's drawing is in its figure_* function (report_depth.figure_depth);
    # the numbers it prints stay in main and are mutated.
    "experiments": {
        "source_paths": ["experiments/"],
        "only_mutate": [],
        "do_not_mutate": ["experiments/parent_death.py", "experiments/ann_singularity.py",
                          "experiments/report_camera.py"],
        # module.function names (regex, whole name) whose mutants are not sampled
        "skip_functions": [
            r"experiments\.\w+\.(figure_\w*|plot_\w*|write_\w*figures|_draw\w*|_image_axes"
            r"|_save)",
            r"experiments\.parallel\.(runtime_env|ensure_ray|running_head|token_available"
            r"|_is_loopback_address|join_ray|start_local_ray|_token_mode|token_auth_enabled"
            r"|stop_ray|_run_ray|_start_ray)",
        ],
        "tests": ["tests/test_mut_montecarlo_summary.py", "tests/test_mut_report_text.py",
                  "tests/test_mut_study_stats.py", "tests/test_mut_montecarlo_args.py",
                  "tests/test_mut_trial_stream.py", "tests/test_mut_study_text.py",
                  "tests/test_mut_train_config.py", "tests/test_mut_trial_draws.py",
                  "tests/test_study_montecarlo.py", "tests/test_study_compare.py",
                  "tests/test_study_training.py", "tests/test_study_calibrate.py",
                  "tests/test_montecarlo.py", "tests/test_cli_flags.py",
                  "tests/test_bad_input.py", "tests/test_metrics_io.py",
                  "tests/test_parallel.py", "tests/test_pattern_shards.py",
                  "tests/test_seeds.py", "tests/test_calibrate.py", "tests/test_versus.py",
                  "tests/test_report_depth.py", "tests/test_ann_evaluation.py",
                  "tests/test_ann_train.py", "tests/test_ann_gain_networks.py",
                  "tests/test_rives.py", "tests/test_new_law_registry.py",
                  # the tests of the survivors of seed 1 and the others that reach
                  # experiments/ code in-process (run.py, the training pipeline, the
                  # checkpoints compare loads, shard loading), test_meshcat_page.py (the
                  # runner's live-Meshcat lines; Chromium, ~10 s, reached only by the
                  # runner's functions); not test_signals.py (subprocesses only)
                  "tests/test_gaps_compare_training.py",
                  "tests/test_gaps_montecarlo_watch.py", "tests/test_mut_experiments_gaps.py",
                  "tests/test_mut_experiments_seed4.py", "tests/test_mut_experiments_seed5.py",
                  "tests/test_mut_experiments_seed6.py", "tests/test_mut_experiments_seed7.py",
                  "tests/test_mut_experiments_seed100.py", "tests/test_mut_experiments_classes.py",
                  "tests/test_mut_experiments_classes_io.py",
                  "tests/test_ann_teachers.py", "tests/test_ann_chapter.py",
                  "tests/test_ann_scenario_params.py", "tests/test_ann_checkpoint_strict.py",
                  "tests/test_scenarios.py", "tests/test_security.py",
                  "tests/test_meshcat_page.py", "tests/test_meshcat_host_warning.py",
                  "tests/test_report_text_widths.py",
                  "tests/test_laws_montecarlo_figure.py", "tests/test_loopback_hosts.py"],
        "deselect": "not ray and not token_head and not serve_keeps and not meshcat_host",
    },
    # The compiled kernels (common/jit.py's @njit functions of vision/, models/, controllers/):
    # mutmut does not mutate a decorated function, so none of the packages above has their
    # mutants; tools/mutation_kernels.py makes them with mutmut's operators and runs each as
    # numba compiles it (a fresh numba cache per mutant). The tests are those of vision's and
    # the laws' lists and the kinematics' and the network law's that call a kernel.
    "kernels": {
        "mode": "kernels",
        "source_paths": ["vision/", "models/", "controllers/"],
        "only_mutate": [],
        "tests": ["tests/test_jit.py", "tests/test_kinematics.py", "tests/test_ann_kernels.py",
                  "tests/test_ann_law.py"],  # + vision's and the laws' lists (below)
    },
}
PACKAGES["kernels"]["tests"] = list(dict.fromkeys(
    PACKAGES["kernels"]["tests"] + PACKAGES["vision"]["tests"] + PACKAGES["laws"]["tests"]))
COPY = ["common", "vision", "models", "controllers", "diagrams", "simulation", "experiments",
        "scenarios", "tests", "run.py", "pyproject.toml"]
KILLED = ("killed", "timeout")


def toml_list(xs) -> str:
    return "[" + ", ".join(json.dumps(x) for x in xs) + "]"


def prepare(name: str, spec: dict) -> Path:
    work = OUT / name
    if work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)
    for item in COPY:
        src = ROOT / item
        if src.is_dir():
            shutil.copytree(src, work / item, ignore=shutil.ignore_patterns(
                "__pycache__", "*.pyc", ".hypothesis"))
        else:
            shutil.copy2(src, work / item)
    tests = [t for t in spec["tests"] if (ROOT / t.split("::")[0]).exists()]  # file or test
    if spec.get("deselect"):  # -k: the stats run collects the selection with it
        tests += ["-k", spec["deselect"]]
    section = [
        "", "[tool.mutmut]",
        f"source_paths = {toml_list(spec['source_paths'])}",
        f"also_copy = {toml_list([c + '/' for c in COPY if (ROOT / c).is_dir()] + ['run.py'])}",
        f"pytest_add_cli_args_test_selection = {toml_list(tests)}",
        'pytest_add_cli_args = ["-p", "no:cacheprovider", "-q", "-x"]',
        # The clean run in xdist workers, not in mutmut's own process: a test that renders
        # (GL or VTK) there leaves a GL context that every forked mutant inherits, and a
        # mutant's test that renders then aborts (SIGABRT, "suspicious").
        'pytest_add_cli_args_clean_run = ["-n", "2"]',
        'disable_mutation_types = ["string.wrap", "string.lower", "string.upper", '
        '"string.method.swap"]',
    ]
    for key in ("only_mutate", "do_not_mutate"):
        if spec.get(key):
            section.append(f"{key} = {toml_list(spec[key])}")
    with open(work / "pyproject.toml", "a") as f:
        f.write("\n".join(section) + "\n")
    return work


NICE = 19  # --nice


def mutmut(work: Path, *args: str, nice: bool = False, log=None) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}  # mutants/ must win
    env.update(MPLBACKEND="Agg", HYPOTHESIS_PROFILE="mutation")
    # `python -m mutmut`, not the venv's `mutmut` script: a script's shebang names the
    # interpreter of the venv it was installed from, which a moved or shared venv may lack.
    cmd = (["nice", "-n", str(NICE)] if nice else []) + [sys.executable, "-m", "mutmut", *args]
    return subprocess.run(cmd, cwd=work, env=env, text=True, stdout=log or subprocess.PIPE,
                          stderr=subprocess.STDOUT)


def results(work: Path) -> dict[str, str]:
    out = mutmut(work, "results", "--all", "true").stdout
    status = {}
    for line in out.splitlines():
        m = re.match(r"\s*(\S+__mutmut_\d+): (.+)$", line)
        if m:
            status[m.group(1)] = m.group(2).strip()
    return status


def module_of(mutant: str) -> str:
    return mutant.split(".x\u01c1")[0].split(".x_")[0]


def function_of(mutant: str) -> str:
    """'pkg.mod.x_fn__mutmut_3' -> 'pkg.mod.fn'; a method's 'pkg.mod.xǁClsǁfn__mutmut_3' ->
    'pkg.mod.Cls.fn'."""
    module = module_of(mutant)
    rest = mutant[len(module) + 1:].rsplit("__mutmut_", 1)[0]
    return f"{module}.{rest[2:] if rest.startswith('x_') else rest[2:].replace(chr(0x1c1), '.')}"


def skipped(spec: dict, mutant: str) -> bool:
    return any(re.fullmatch(p, function_of(mutant)) for p in spec.get("skip_functions", []))


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    if n == 0:
        return (float("nan"), float("nan"))
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (c - h, c + h)


def sample_names(work: Path, size: int, seeds: list[int], only: list[str] | None = None,
                 spec: dict | None = None) -> tuple[dict[int, list[str]], int]:
    """Generate the mutants and the test map (a run filtered to no mutant stops right after
    them), then per seed a seeded sample of `size` names (all with size 0) of those in the
    modules `only` (all modules when empty) and not in the package's skip_functions, and the
    total count of those."""
    mutmut(work, "run", "__no_such_mutant__", nice=True)
    names = sorted(n for n in results(work) if not skipped(spec or {}, n))
    if only:
        names = [n for n in names if module_of(n) in only]
        if not names:
            raise SystemExit(f"--only {' '.join(only)}: no mutant is in these modules")
    if size and size < len(names):
        return {s: sorted(random.Random(s).sample(names, size)) for s in seeds}, len(names)
    return {s: names for s in seeds}, len(names)


def summarize(name: str, work: Path, seconds: float, total: int | None = None,
              sample: dict | None = None, names: list[str] | None = None,
              suffix: str = "") -> dict:
    """Counts of the checked mutants (of `names` only, if given), written to
    out/mutation/<name><suffix>.json and <name><suffix>_survivors.txt."""
    keep = set(names) if names is not None else None
    status = {m: s for m, s in results(work).items()
              if s != "not checked" and (keep is None or m in keep)}
    counts = Counter(status.values())
    per_module: dict[str, Counter] = {}
    for m, s in status.items():
        per_module.setdefault(module_of(m), Counter())[s] += 1

    def rate(c: Counter) -> float:
        n = sum(c.values()) - c.get("skipped", 0)
        return sum(c.get(k, 0) for k in KILLED) / n if n else float("nan")

    survivors = sorted(m for m, s in status.items() if s not in KILLED + ("skipped",))
    with open(OUT / f"{name}{suffix}_survivors.txt", "w") as f:
        for m in survivors:
            f.write(f"=== {m}: {status[m]}\n{mutmut(work, 'show', m).stdout}\n")
    n_run = sum(counts.values()) - counts.get("skipped", 0)
    n_killed = sum(counts.get(k, 0) for k in KILLED)
    summary = {
        "package": name, "date_utc": dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M"),
        "seconds": round(seconds), "mutants_total": total, "mutants_run": sum(counts.values()),
        "counts": dict(counts), "kill_rate": rate(counts),
        "kill_rate_95ci": wilson(n_killed, n_run),
        "modules": {k: {"counts": dict(v), "kill_rate": rate(v)}
                    for k, v in sorted(per_module.items())},
        "tests": PACKAGES[name]["tests"], "sample": sample,
        "survivors": {m: status[m] for m in survivors},
    }
    (OUT / f"{name}{suffix}.json").write_text(json.dumps(summary, indent=1))
    return summary


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("packages", nargs="*", choices=list(PACKAGES),
                    default=[n for n in PACKAGES if PACKAGES[n].get("mode") != "kernels"])
    ap.add_argument("--jobs", type=int, default=2, help="mutmut --max-children")
    ap.add_argument("--sample", type=int, default=200,
                    help="run a seeded sample of this many mutants per package (0: all)")
    ap.add_argument("--seed", type=int, nargs="+", default=[0],
                    help="seed of the sample (0 is the reference sample; tests written "
                    "against one sample are measured on another); several seeds run their "
                    "samples' union once and report each sample")
    ap.add_argument("--only", nargs="+", default=[], metavar="MODULE",
                    help="only mutants of these modules, e.g. vision.mark_detection")
    ap.add_argument("--report-only", action="store_true",
                    help="summarize an existing out/mutation/<package> run")
    ap.add_argument("--resume", action="store_true",
                    help="kernels only: go on with the mutants of an interrupted run")
    ap.add_argument("--nice", type=int, default=19, choices=range(0, 20), metavar="0..19",
                    help="niceness of the mutmut runs (default 19)")
    args = ap.parse_args(argv)
    global NICE
    NICE = args.nice
    OUT.mkdir(parents=True, exist_ok=True)
    for name in args.packages:
        if PACKAGES[name].get("mode") == "kernels":
            import mutation_kernels
            mutation_kernels.run(PACKAGES[name], OUT, OUT / name, prepare, args.sample, args.seed,
                                 args.only, NICE, resume=args.resume or args.report_only)
            continue
        t0 = time.monotonic()
        work = OUT / name
        total, samples = None, {seed: None for seed in args.seed}
        if not args.report_only:
            work = prepare(name, PACKAGES[name])
            samples, total = sample_names(work, args.sample, args.seed, args.only,
                                          PACKAGES[name])
            union = sorted(set().union(*samples.values()))
            with open(OUT / f"{name}.log", "w") as log:
                mutmut(work, "run", "--max-children", str(args.jobs), *union, nice=True,
                       log=log)
        for seed, names in samples.items():
            suffix = "" if len(samples) == 1 else f"_seed{seed}"
            s = summarize(name, work, time.monotonic() - t0, total,
                          {"size": args.sample, "seed": seed, "only": args.only}, names,
                          suffix)
            c = s["counts"]
            lo, hi = s["kill_rate_95ci"]
            print(f"{name} (seed {seed}): {s['kill_rate']:.1%} killed (95 % CI "
                  f"{lo:.1%}-{hi:.1%}): {c.get('killed', 0)} killed, {c.get('timeout', 0)} "
                  f"timeout, {c.get('survived', 0)} survived, {c.get('no tests', 0)} no tests "
                  f"of {s['mutants_run']} run ({total} generated), {s['seconds']} s")
            for mod, v in s["modules"].items():
                print(f"    {mod:40s} {v['kill_rate']:.1%}  {v['counts']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
