"""A lab's own trained detector as an ONNX model, run by onnxruntime on the CPU.

The contract (docs/vision.md section 5):

- **input**: one float32 tensor ``[1, 3, H_in, W_in]`` (NCHW), RGB, values in [0, 1]: the
  distorted frame resized to ``W_in x H_in`` (``cv2.INTER_AREA``). ``H_in``, ``W_in`` come from
  the model's input shape, or from ``input_size`` when the model leaves them dynamic.
- **output**, by ``head``:

  - ``heatmap``: one tensor ``[1, K, h, w]``, ``K = len(tool_ids)``, channel ``k`` the
    probability map of tool ``k`` (values in [0, 1]: the model applies its own sigmoid). The
    point is the peak refined by the weighted centroid of its 3x3 neighbourhood, scaled to frame
    pixels (pixel centres aligned); its confidence is the peak's value.
  - ``keypoints``: one tensor ``[1, K, 3]``: ``(u, v)`` in [0, 1] of the input's width and height
    and a confidence in [0, 1], per tool.

A point whose confidence is below ``min_conf`` is not reported. An output of another shape, with
a non-finite value or with values outside [0, 1] is garbage: :class:`DetectorError`, nothing is
published for the frame. No weights are downloaded: ``model_path`` is a local file.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Literal

import cv2
import numpy as np
from pydantic import Field

from lapctl.config.models import Strict
from lapctl.vision.detectors import Detection, DetectorContext, DetectorError, Image
from lapctl.vision.detectors import Detector as _Base

_TOL = 1e-3


class OnnxOptions(Strict):
    """``[detector] options`` of the ONNX detector."""

    model_path: str
    head: Literal["heatmap", "keypoints"] = "heatmap"
    tool_ids: Annotated[list[Annotated[str, Field(min_length=1, max_length=64)]],
                        Field(min_length=1, max_length=64)]
    # (W_in, H_in) for a model with a dynamic input size.
    input_size: Annotated[list[Annotated[int, Field(ge=8, le=4096)]],
                          Field(min_length=2, max_length=2)] | None = None
    min_conf: Annotated[float, Field(ge=0.0, le=1.0)] = 0.3
    threads: Annotated[int, Field(ge=1, le=8)] = 1


class OnnxDetector(_Base):
    """ONNX detector (see the module docstring)."""

    name = "onnx"
    Options = OnnxOptions

    def __init__(self, options: OnnxOptions, context: DetectorContext) -> None:
        super().__init__(options, context)
        self.opts = options
        try:
            import onnxruntime as ort
        except ImportError as e:
            raise DetectorError("the onnx detector needs onnxruntime: pip install "
                                "'lapctl[onnx]'") from e
        path = Path(options.model_path).expanduser()
        if not path.is_absolute():
            path = Path(context.base_dir) / path
        if not path.is_file():
            raise DetectorError(f"onnx detector: model file {path} does not exist")
        so = ort.SessionOptions()
        so.intra_op_num_threads = options.threads
        so.inter_op_num_threads = 1
        try:
            self._sess = ort.InferenceSession(str(path), sess_options=so,
                                              providers=["CPUExecutionProvider"])
        except Exception as e:
            raise DetectorError(f"onnx detector: {path} does not load: {type(e).__name__}: "
                                f"{e}") from e
        ins, outs = self._sess.get_inputs(), self._sess.get_outputs()
        if len(ins) != 1 or len(outs) < 1:
            raise DetectorError(f"onnx detector: {path} has {len(ins)} inputs and {len(outs)} "
                                "outputs; the contract is one input, one output")
        shape = list(ins[0].shape)
        if len(shape) != 4 or shape[1] not in (3, "3"):
            raise DetectorError(f"onnx detector: input shape {shape} is not [1, 3, H, W]")
        if isinstance(shape[2], int) and isinstance(shape[3], int):
            self._size = (int(shape[3]), int(shape[2]))
        elif options.input_size is not None:
            self._size = (options.input_size[0], options.input_size[1])
        else:
            raise DetectorError(f"onnx detector: input shape {shape} is dynamic: set "
                                "detector.options.input_size = [W, H]")
        self._in = ins[0].name
        self._out = outs[0].name
        self._k = len(options.tool_ids)

    def _input(self, image: Image) -> np.ndarray[Any, Any]:
        x = cv2.resize(image, self._size, interpolation=cv2.INTER_AREA)
        x = cv2.cvtColor(x, cv2.COLOR_BGR2RGB).astype(np.float32) * (1.0 / 255.0)
        return np.ascontiguousarray(x.transpose(2, 0, 1)[None])

    def detect(self, image: Image) -> list[Detection]:
        """The model's points above ``min_conf``; :class:`DetectorError` on garbage."""
        try:
            y = self._sess.run([self._out], {self._in: self._input(image)})[0]
        except Exception as e:
            raise DetectorError(f"onnx detector: inference failed: {type(e).__name__}: {e}") \
                from e
        y = np.asarray(y)
        if y.dtype.kind != "f":
            raise DetectorError(f"onnx detector: output dtype {y.dtype} is not floating point")
        if not np.all(np.isfinite(y)):
            raise DetectorError("onnx detector: output has non-finite values")
        h_img, w_img = image.shape[:2]
        if self.opts.head == "heatmap":
            return self._heatmap(y, w_img, h_img)
        return self._keypoints(y, w_img, h_img)

    def _check_unit(self, a: np.ndarray[Any, Any], what: str) -> None:
        lo, hi = float(a.min()), float(a.max())
        if lo < -_TOL or hi > 1.0 + _TOL:
            raise DetectorError(f"onnx detector: {what} ranges {lo:.3g}..{hi:.3g}, outside "
                                "[0, 1] (garbage, or a head without its sigmoid)")

    def _heatmap(self, y: np.ndarray[Any, Any], w_img: int, h_img: int) -> list[Detection]:
        if y.ndim != 4 or y.shape[0] != 1 or y.shape[1] != self._k:
            raise DetectorError(f"onnx detector: heat-map output shape {list(y.shape)}, "
                                f"expected [1, {self._k}, h, w]")
        self._check_unit(y, "heat-map")
        _, _, h, w = y.shape
        out = []
        for k, tid in enumerate(self.opts.tool_ids):
            m = y[0, k].astype(np.float64)
            j = int(np.argmax(m))
            r, c = divmod(j, w)
            peak = float(m[r, c])
            if peak < self.opts.min_conf:
                continue
            r0, r1, c0, c1 = max(0, r - 1), min(h, r + 2), max(0, c - 1), min(w, c + 2)
            win = m[r0:r1, c0:c1]
            rr, cc = np.mgrid[r0:r1, c0:c1]
            s = float(win.sum())
            cy = float((win * rr).sum() / s) if s > 0 else float(r)
            cx = float((win * cc).sum() / s) if s > 0 else float(c)
            u = (cx + 0.5) * w_img / w - 0.5
            v = (cy + 0.5) * h_img / h - 0.5
            out.append(Detection(tid, u, v, min(1.0, max(0.0, peak))))
        return out

    def _keypoints(self, y: np.ndarray[Any, Any], w_img: int, h_img: int) -> list[Detection]:
        if y.shape != (1, self._k, 3):
            raise DetectorError(f"onnx detector: keypoint output shape {list(y.shape)}, "
                                f"expected [1, {self._k}, 3]")
        self._check_unit(y, "keypoint output")
        out = []
        for k, tid in enumerate(self.opts.tool_ids):
            u, v, c = (float(x) for x in y[0, k])
            c = min(1.0, max(0.0, c))
            if c < self.opts.min_conf:
                continue
            out.append(Detection(tid, u * w_img - 0.5, v * h_img - 0.5, c))
        return out


__all__ = ["OnnxDetector", "OnnxOptions"]
