"""PyTorch side of mvss-geo: segmentation embedding networks, losses, clustering,
the SfMLearner pose network and the MVSS adaptation trainer."""
