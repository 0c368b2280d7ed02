"""Errors of the depth service, importable without torch or PyBullet (the CLI catches them)."""


class DepthDataError(ValueError):
    """The data set on disk is missing, corrupt, or was rendered for another camera."""


class DepthModelError(ValueError):
    """A weights, TorchScript or ONNX file is missing, corrupt, or breaks the model contract."""
