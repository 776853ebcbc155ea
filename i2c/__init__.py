"""i2c: LQR and Input Inference for Control (Watson, Abdulsamad, Peters, CoRL 2019) on fgraph."""
