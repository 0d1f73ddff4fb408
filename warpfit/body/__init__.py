"""The body model: an open PCA body (20 shape components, a MakeHuman skeleton, linear blend skinning).

``model``      BodyModel: load, forward (NumPy and Warp), joints; ``build``: the model built from the MakeHuman
               assets; ``params``: BodyParams (shape, pose, translation); ``poses``: named poses and gaits;
``rotations``  axis-angle <-> rotation matrices
"""
