"""The camera end: ``lapctl vision`` turns an endoscope's video into ``in/keypoints``.

Sources (:mod:`lapctl.vision.sources`), the calibrated lens and its undistortion
(:mod:`lapctl.vision.lens`), detector plugins (:mod:`lapctl.vision.detectors`), the node
(:mod:`lapctl.vision.node`), a deterministic CPU renderer of the endoscope's view
(:mod:`lapctl.vision.render`) and the calibration of the camera and the hand-eye transform
(:mod:`lapctl.vision.calibration`, the commands in :mod:`lapctl.vision.calibrate`, rendered
views with a known truth in :mod:`lapctl.vision.calibration_views`). docs/vision.md describes them and their measured figures.
"""
