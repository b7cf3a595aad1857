# The chapter's case study (same task as case_study.yaml) servoed by position-based visual
# servoing (Chaumette & Hutchinson 2006, Part I, Sec. IV): the target pose is estimated from
# the image each frame (PnP on the 8 known marks, warm-started from the previous frame), and
# the camera moves on a straight line to the goal while theta u decays exponentially.
description: "Case study with PBVS (pose by PnP on the marks; features c*t_c and theta u)"
controller:
  name: pbvs
  pbvs:
    gain: 4.0
    pose: estimated
    max_rms_px: 20.0
duration_s: 5.0
