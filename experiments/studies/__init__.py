"""The studies (layer 4): the shared statistics (``statistics``); the loss study (``losses``), the
uncertainty measurement (``uncertainty``) and the reprojection diagnosis (``reprojection``)."""
