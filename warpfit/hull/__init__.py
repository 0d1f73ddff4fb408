"""The visual hull and the skeleton embedded in it (after Baran & Popovic).

``visual_hull``     a frame's hull carved from its views (``warpfit.ops.carve``), meshed (``carve``), and the mask
                    pieces it does not explain dropped
``skeleton``        the template skeleton embedded in a hull: ``medial`` (inside distance, medial spheres and their
                    graph), ``embedding`` (labelling, placing, refining), ``arm_search``, ``template``
``frame_skeletons`` the skeletons a frame starts from (the hull's, and one carved again around the body)
``camera_check``    ``warpfit check``: cameras whose silhouettes the others' hull does not explain
                    (``consistency``: the measure; ``camera_diagnosis``: what is wrong and what to fix)
"""
