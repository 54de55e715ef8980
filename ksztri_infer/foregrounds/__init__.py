"""Foreground-bias templates ΔC_L^KK: residual maps after the measurement's own source
subtraction and ILC, their K spectra, the analytic Poisson trispectrum, files and plots
(``docs/foregrounds.md``)."""
