"""scancov training package.

The trainer (``python -m scancov_train train|evaluate|card``; see training/README.md)
and :mod:`scancov_train.fixtures`, which writes small, untrained ONNX models that
follow the model contract (DESIGN.md section 5) for the Rust tests.
"""

__version__ = "0.1.0"
