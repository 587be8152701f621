"""Training (layer 1): the loop on one page (``loop.train_and_evaluate``) and its progress bar."""
