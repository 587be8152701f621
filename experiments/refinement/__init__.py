"""Refinement of regressed poses on a map of the training images (docs/refinement.md).

``geometry`` (camera poses as COLMAP's ``cam_from_world``, the pose distance that picks frames seeing the
same place, epipolar distances of known poses), ``features`` (SIFT of a stored frame, descriptor
matching), ``mapping`` (a training split's map: features, pose-prior pairs, triangulation from the known
poses, written as a COLMAP model with its database), ``refine`` (a query's 2D-3D matches against the map
frames its prior picks, RANSAC PnP with non-linear refinement, the kept-or-refined decision).
"""
