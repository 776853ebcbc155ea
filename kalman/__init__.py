"""kalman: filtering, smoothing and parameter learning of linear Gaussian state-space models on fgraph."""
