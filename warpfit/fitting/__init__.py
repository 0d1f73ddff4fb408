"""Fitting the body model to a frame's silhouettes.

``objective``        the smooth contour form of the paper's Eq. 4-5 on the posed mesh, with Warp adjoints
``model_objective``  that objective as a function of the body model's parameters
``optimize``         fit_frame: L-BFGS-B phases (shape, pose, both) over an image pyramid
``sequence``         one shape fitted to several frames together
``ik``, ``skeleton_ik``  the body posed onto a hull skeleton by inverse kinematics
``escape``           restarts of a fit out of a wrong basin
"""
