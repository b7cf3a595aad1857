"""The servo diagram's Meshcat wiring (from simulation/'s seed-7 and seed-8 survivors,
docs/mutation.md): given a Meshcat, the diagram holds a MeshcatVisualizer of its scene
graph and the ServoDiagram hands it back; without one, none."""

from __future__ import annotations

from pydrake.geometry import MeshcatVisualizer

from simulation.build import make_law, resolve_task
from simulation.scenario import load_scenario
from simulation.servo import build_servo_diagram
from simulation.visualization import start_meshcat


def test_a_meshcat_gets_a_visualizer_in_the_diagram_and_none_without(kin):
    s = load_scenario("case_study", ["duration_s=0.1"])
    task = resolve_task(s, kin)
    meshcat, note = start_meshcat("localhost")
    assert note == ""  # loopback only
    servo = build_servo_diagram(task, make_law(s, task, kin), meshcat=meshcat)
    visualizers = [x for x in servo.diagram.GetSystems() if isinstance(x, MeshcatVisualizer)]
    assert len(visualizers) == 1
    assert servo.visualizer is visualizers[0]
    bare = build_servo_diagram(task, make_law(s, task, kin))
    assert bare.visualizer is None
    assert not any(isinstance(x, MeshcatVisualizer) for x in bare.diagram.GetSystems())
