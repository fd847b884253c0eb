"""Target extraction: the region of interest, the robust (LMedS) plane, the inliers and the residual
series per scanning line (docs/method.md, steps 2-6)."""
