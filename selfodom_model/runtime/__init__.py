"""What running a trained network needs, without the trainer: shared by training and evaluation.

- :mod:`.inputs`: the transforms a network's inputs go through (uint8 images -> float [0,1], resize,
  IMU into the camera frame), so evaluation feeds a network exactly what training fed it;
- :mod:`.torchscript`: the wing's one TorchScript loader and the exports' metadata record;
- :mod:`.weights`: files that hold weights (RUN folders, trainer checkpoints, state dicts, exported
  TorchScript), which checkpoint of a run to use (``best`` | ``last``), strict loading, and
  :func:`~selfodom_model.runtime.weights.load_posenet` (a trained PoseNet and how to feed it).

Nothing here imports :mod:`selfodom_model.training` (``tests/test_runtime.py`` checks it), so
:mod:`selfodom_model.evaluate` stays off the trainer.
"""
