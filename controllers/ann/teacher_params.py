"""The scenario wins: a network's gains and thresholds come from the scenario, compared with
the parameters its teacher was run with (recorded in the checkpoint)."""

from __future__ import annotations

from controllers.ann.errors import CheckpointError

# What a network can serve when the scenario's value differs from the one its teacher was
# run with: the gain networks learn only the inverse maps, so the analytic gains and the
# RIVES phase thresholds around them are the scenario's; everything else must match. PBVS,
# 2 1/2-D and partitioned IBVS keep every parameter analytic (their networks learn only the
# inverse maps, controllers.ann.teachers), so the scenario's values serve.
SERVED = {"ibvs": ("gain",),
          "rives": ("gain", "translation_gain", "switch_threshold", "final_px"),
          "pbvs": ("gain", "pose", "max_rms_px"),
          "ibvs2half": ("gain",),
          "partitioned": ("gain", "rotation_gain", "translation_gain")}


def resolve_teacher_params(
    meta: dict, scenario_params: dict | None, source: str = "<in memory>"
) -> tuple[dict, list[str]]:
    """(the parameters the law runs with, the differences from the checkpoint's teacher).

    meta: the checkpoint's metadata (teacher, form, teacher_params); scenario_params: the
    scenario's section of the teacher (controller.<teacher> as a dict), or None to run with
    the recorded ones. The scenario wins where the network can serve its value (each
    difference is returned as a note for the run summary); elsewhere a difference raises
    CheckpointError naming the key, both values and the checkpoint.
    """
    teacher = meta.get("teacher", "?")
    recorded = dict(meta.get("teacher_params", {}))
    if scenario_params is None:
        return recorded, []
    served = SERVED.get(teacher, ())
    notes = []
    for key, value in scenario_params.items():
        if key not in recorded:
            notes.append(f"controller.{teacher}.{key} = {value!r} (not recorded in the "
                         "checkpoint)")
            continue
        if value == recorded[key]:
            continue
        if key not in served:
            raise CheckpointError(
                f"{source}: controller.{teacher}.{key} = {value!r}, but the network was taught "
                f"with {recorded[key]!r} and cannot serve another value (it learned that part "
                f"of the command); use {recorded[key]!r} or a checkpoint taught with {value!r}")
        notes.append(f"controller.{teacher}.{key} = {value!r} (the checkpoint's teacher ran "
                     f"with {recorded[key]!r})")
    return {**recorded, **scenario_params}, notes
