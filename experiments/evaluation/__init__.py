"""Evaluation (layer 2): ``pipeline.evaluate`` over a dataset split, its predictions (``predictions``),
reports (``reporting``), figures (``plots``), the point-cloud error (``point_cloud``), retrieval
(``retrieval``), the uncertainty metrics (``uncertainty_metrics``) and the mean-pose baseline (``baselines``)."""
