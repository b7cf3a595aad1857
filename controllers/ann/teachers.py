"""Which laws can teach the gain networks, and the inverse maps each one's network learns.

Every law declares the inverse maps it applies (its class attribute `inverse_maps`): J_C^-1
(`joint`, shared by every law) and its own image- or task-side map. A network taught by a
law learns exactly those maps and applies them to that law's analytic task error
(controllers.ann.law); everything else in the law (features, task error, gains, phases,
memory, the pose estimate) stays the teacher's own code. The maps (network inputs -> output,
N marks; controllers.ann.inputs):

    joint   sin, cos of q2..q5 (8; older: q2..q6, 10) -> J_C(q6 = 0)^-1    (6 x 6)   every law
    image   s, 1/Z, mask (4N)      -> L^+ diag(fx, fy)                    (6 x 2N)  ibvs, rives
    trans   s, 1/Z (3N)            -> L_v^+ diag(fx, fy)                  (3 x 2N)  rives
    xy      s, 1/Z, mask (4N)      -> L_xy^+ diag(fx, fy)                 (4 x 2N)  partitioned
    point   x, y, Z of one mark (3) -> L_v^-1 of its (x, y, log Z)        (3 x 3)   ibvs2half
    (none)                                                                          pbvs
"""

from __future__ import annotations

from controllers.ibvs import IbvsLaw
from controllers.ibvs2half import Ibvs2HalfLaw
from controllers.partitioned import PartitionedLaw
from controllers.pbvs import PbvsLaw
from controllers.rives import RivesLaw

TEACHER_LAWS = {law.name: law for law in (RivesLaw, IbvsLaw, PbvsLaw, Ibvs2HalfLaw,
                                          PartitionedLaw)}
TEACHERS = tuple(TEACHER_LAWS)  # rives, ibvs, pbvs, ibvs2half, partitioned
TEACHER_NETS = {name: frozenset(law.inverse_maps) for name, law in TEACHER_LAWS.items()}
JOINT_SHAPES = ((8, 6, 6), (10, 6, 6))  # q6 by wrist_roll_map / q6 learned (older)


def net_shape(name: str, num_points: int) -> tuple[int, int, int]:
    """(inputs, rows, cols) of map `name` for N = num_points marks (joint: the 8-input one)."""
    n = int(num_points)
    shapes = {"joint": JOINT_SHAPES[0], "image": (4 * n, 6, 2 * n), "trans": (3 * n, 3, 2 * n),
              "xy": (4 * n, 4, 2 * n), "point": (3, 3, 3)}
    if name not in shapes:
        raise ValueError(f"gain network {name!r}: expected one of {list(shapes)}")
    return shapes[name]


def check_teacher(teacher: object, source: str) -> str:
    """`teacher` if it is a law that can teach the networks, else ValueError naming it (the
    network itself, `ann`, cannot teach)."""
    if teacher not in TEACHER_LAWS:
        why = " (the network cannot teach itself)" if teacher == "ann" else ""
        raise ValueError(f"{source}: teacher {teacher!r}{why} is not one of {list(TEACHERS)}")
    return str(teacher)
