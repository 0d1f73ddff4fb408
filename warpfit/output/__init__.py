"""What a fit writes: a frame's files (``files``), the summary and report (``report``), pictures of the fitted
body (``render``) and the motion files of a sequence (``motion``: glTF, BVH, TRC, npz)."""
