"""The multilevel radial basis function (MRBF) engine. Knows nothing about faces."""
