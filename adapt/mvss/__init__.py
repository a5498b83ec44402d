"""MVSS self-supervised adaptation: frame pairs, pose providers, the multi-view losses and the trainer."""
