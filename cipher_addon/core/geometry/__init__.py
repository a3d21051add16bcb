"""Multi-view geometry: feature matching, two-view pose, dense depth and pipe fits, Sim(3) alignment."""
