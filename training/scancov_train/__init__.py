"""scancov training package.

For now this holds only :mod:`scancov_train.fixtures`, which writes small,
untrained ONNX models that follow the model contract (DESIGN.md section 5) and
are used by the Rust tests. They are never trained models.
"""

__version__ = "0.1.0"
