"""Capture: what a recording gives the fit, per frame — calibrated cameras and their silhouettes.

``cameras``      the Camera (intrinsics, extrinsics, distortion) as host code and kernels see it
``calibration/`` calibration files in the formats labs use: find, read, write, convert, resized images
``folder``       a capture folder (FORMATS.md) opened: frames, masks, images, videos (``media``, ``frames``)
``masks``        mask clean-up and the image pyramid's downsampling; ``segmentation``, ``plates``: masks from
                 colour frames (person segmentation, temporal-median or empty-scene plates); ``sheets``: contact
                 sheets to judge them
``up``           the world's up axis and floor; ``views``: a frame's cameras with their masks
``memory``       an in-memory capture (synthetic) seen as a folder; ``ground_truth``: a synthetic capture's truth
"""
