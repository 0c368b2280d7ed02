"""Errors of the depth service and the names the CLI offers, importable without torch or PyBullet."""

EXPORT_FORMATS = ("onnx", "torchscript")  # what `sesa depth export` writes (model.export_model)


class DepthDataError(ValueError):
    """The data set on disk is missing, corrupt, or was rendered for another camera."""


class DepthModelError(ValueError):
    """A weights, TorchScript or ONNX file is missing, corrupt, or breaks the model contract."""
