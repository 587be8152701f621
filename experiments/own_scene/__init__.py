"""Your own scene: photos or a video -> a COLMAP scene directory (``reconstruction``), its inputs checked
first (``inputs``, ``cameras``, ``video``, ``scene_dir``), COLMAP in stages (``colmap_run``), the report in
words (``report``), the ``lam`` rule (``lam_rule``) and the check against rendered ground truth (``check``)."""
