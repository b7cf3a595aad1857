# The chapter's case study servoed by XY/Z-partitioned IBVS (Corke & Hutchinson 2001): the
# optical-axis rotation and translation follow a segment's image angle and the square root
# of the marks' image area; the other four components come from the point features.
description: "Case study with partitioned IBVS (z rotation and z translation decoupled)"
controller:
  name: partitioned
  partitioned:
    gain: 4.0
    rotation_gain: 4.0
    translation_gain: 2.0
duration_s: 5.0
