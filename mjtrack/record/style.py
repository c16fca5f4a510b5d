"""Colours shared by every view of a run (MCAP scene, Rerun, video), RGBA in [0, 1].

UAV i has ``mjtrack.scene.uav_colours(N)[i]`` everywhere.
"""

TARGET_RGBA = (0.9, 0.15, 0.1, 1.0)
INITIAL_LINK_RGBA = (0.15, 0.45, 1.0, 0.9)   # links of G_0, which the controller keeps
OTHER_LINK_RGBA = (0.55, 0.55, 0.55, 0.6)    # links formed later
ESTIMATE_ALPHA = 0.25                        # fill of the 2-sigma ellipses
