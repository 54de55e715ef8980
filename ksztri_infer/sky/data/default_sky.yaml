# ksztri simulate: the built-in default sky (keys: ksztri_infer/sky/schema.py and
# docs/simulator.md). A user config is merged over this file key by key.
seed: 0

geometry:
  kind: flat               # flat: a periodic flat patch; car: CAR maps on the sphere (docs/sphere.md)
  shape: [2400, 2400]      # (ny, nx) pixels: 20 deg x 20 deg at 0.5 arcmin (flat only)
  res_arcmin: 0.5
  ra0_deg: 0.0             # CAR WCS centre (flat only)
  dec0_deg: 0.0
  dec_range_deg: null      # car only: [dec0, dec1]; null = pole to pole
  ra_range_deg: null       # car only: [ra0, ra1] eastward, [350, 10] wraps through 0; null = all RA

lmax: 20000                # sky components are band-limited to |l| <= lmax (<= grid Nyquist)

instrument:
  preset: act_dr6_like     # act_dr6_like, so_baseline, so_goal, s4_wide, spt3g_like
  channels: null           # subset of the preset's channels, null = all
  n_splits: null           # null = the preset's number of splits
  overrides: {}            # {channel: {freq_ghz, fwhm_arcmin, noise_uk_arcmin, lknee, alpha}}
  inhomogeneous_noise: true
  hit_scatter: 0.3         # log-normal rms of the relative hit counts
  hit_ell_scale: 100.0     # hit-map smoothness: power ~ exp(-(l/hit_ell_scale)^2)

components:
  cmb:
    enabled: true
    lensed: true
    upsample: 2            # Fourier upsampling of the unlensed map before remapping
    interp_order: 3        # B-spline order of the remapping (3 or 5)
    spectra_file: null     # npz written by scripts/make_cmb_spectra.py; null = shipped
  patchy_ksz:
    enabled: true
    d3000: 1.0             # uK^2; patchy + late = 3.0 (Reichardt et al. 2021)
    l_peak: 2000.0
    rise: 1.0
    fall: 0.3
    cl_file: null          # optional npz/txt with an l-indexed C_l^pkSZ (uK^2), rescaled to d3000
    tautau:
      amplitude: 1.0e-7    # C_L^tautau = A / (1 + (L / l_c)^slope)
      l_c: 300.0
      slope: 2.0
      cl_file: null        # optional l-indexed C_L^tautau, used as is
  late_ksz:
    enabled: true
    d3000: 2.0             # uK^2
    slope: 0.0             # D_l ~ l^slope
  tsz:
    enabled: true
    d3000: 3.42            # uK^2 at nu_ref_ghz (Reichardt et al. 2021)
    nu_ref_ghz: 143.0
    y_min_arcmin2: 1.0e-6
    y_max_arcmin2: 0.05
    slope: 2.0             # dN/dY ~ Y^-slope exp(-Y/y_cut)
    y_cut_arcmin2: 2.0e-3
    theta_pivot_arcmin: 2.0
    y_pivot_arcmin2: 1.0e-4
    theta_slope: 0.2
    theta_scatter: 0.3
    bin_width: 0.2         # ln(theta500) bin width used for painting
  radio:
    enabled: true
    d3000: 3.1             # uK^2 at nu_ref_ghz from sources below s_cal_mjy (Dunkley et al. 2013)
    nu_ref_ghz: 148.0
    s_cal_mjy: 15.0
    slope: 2.1             # dN/dS ~ S^-slope
    s_min_mjy: 0.5
    s_max_mjy: 1000.0
    s_break_mjy: 50.0      # counts steepen to S^-slope_bright above s_break (Euclidean)
    slope_bright: 2.5
    alpha_mean: -0.5
    alpha_std: 0.3
  dusty:
    enabled: true
    d3000: 7.0             # uK^2 at nu_ref_ghz (Poisson CIB; Dunkley 2013, Reichardt 2021)
    nu_ref_ghz: 150.0
    s_cal_mjy: null        # null = all sources
    slope: 2.6
    s_min_mjy: 0.05
    s_max_mjy: 50.0
    beta_mean: 1.5
    beta_std: 0.2
    td_mean: 24.0
    td_lnstd: 0.15
  cib_clustered:
    enabled: true
    d3000: 4.9             # uK^2 at nu_ref_ghz (Dunkley et al. 2013, a_c)
    nu_ref_ghz: 148.0
    index: -1.2            # C_l ~ l^index
    beta: 1.2              # the CIB SED of docs/preprocess.md (SEDs)
    t_cib: 24.0
  point_sources: []        # injected sources: {y_arcmin, x_arcmin, flux_mjy, nu_ref_ghz, sed, ...}

mask:
  apod_arcmin: 60.0
  edge_arcmin: 0.0
  holes: []                # [[y_arcmin, x_arcmin, radius_arcmin], ...]
  galactic_cut_deg: null   # car only: also mask Galactic |b| < this (apodized like the edges)

output:
  dtype: float32           # float32 or float64 FITS data
  apply_fourier_mask: false  # the data maps are delivered unmasked; the analysis applies it
  write_tau: true           # tau.fits: the modulation field of the patchy kSZ (truth for K)
  write_patchy_ksz: false   # patchy_ksz.fits: the unbeamed patchy kSZ map
  catalog_min_mjy: 1.0       # catalog.npz lists sources with S_ref >= this
  catalog_min_y_arcmin2: 1.0e-5  # ... and clusters with Y >= this
