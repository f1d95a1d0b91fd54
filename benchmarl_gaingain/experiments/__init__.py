"""One top-down script per experiment of the paper (``python -m benchmarl_gaingain.experiments.<name>``)."""
