"""The loss study: grids and run configs (``grid``), the results' files (``records``), the runner
(``runner.Study``) and the report (``report``). ``configs/studies/losses.py`` holds its protocol."""
