"""Pure numeric building blocks of the stages (fills, predictors, angles, filters); no frames, no I/O."""
