"""Estimating the tracker's noise from labelled data (``immmot fit``): R from detection residuals, Q per
motion model and the IMM's transitions by likelihood on ground-truth trajectories (:mod:`immmot.fit.preset`)."""
