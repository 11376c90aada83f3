"""The 2D detector trained on renders (issue 25): CenterNet on EfficientNet-Lite0.

config (typed configs) < model (network, targets, losses, decoding) < data (frames, zoom, batches)
< train (trainer, checkpoints) < infer (detect, evaluate) < run (renders + training) < cli.
"""
