"""The run: config composition and presets, the command-line helpers and the stage
registry used by train.py and eval.py."""
