# The chapter's case study servoed by 2 1/2-D visual servoing (Malis, Chaumette & Boudet
# 1999): the rotation from the homography of the virtual plane through three marks, plus the
# extended image coordinates (x, y, log Z/Z*) of one reference mark.
description: "Case study with 2 1/2-D visual servoing (virtual-plane homography + one point)"
controller:
  name: ibvs2half
  ibvs2half:
    gain: 4.0
duration_s: 5.0
