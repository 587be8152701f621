"""Inference (layer 1): the one restored run (``run``: ``restore``, ``load_run``, ``Run``), its estimates
(``estimate``: views, ensemble members, smoothing, sigmas in metres and degrees), the localizer interface
(``localizer``), ensembles (``ensemble``), the export (``exporter``), ``localize``'s files (``pose_files``) and
the split-conformal calibration of the sigmas with its file (``calibration``)."""
