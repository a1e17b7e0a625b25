"""PUBA's renderer: keypoint rollouts to skeleton and photo-animation video."""
