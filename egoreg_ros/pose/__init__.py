"""Camera pose from 2D-3D correspondences and what is derived from it: robust PnP
(:mod:`.pnp`), the permutation test against chance poses (:mod:`.chance`), the published
covariance (:mod:`.covariance`) and similarity alignment to ground truth (:mod:`.alignment`)."""
