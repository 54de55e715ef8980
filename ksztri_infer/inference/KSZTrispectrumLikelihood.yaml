# Defaults of ksztri_infer.inference.cobaya_adapter.KSZTrispectrumLikelihood
likelihood_file: null   # the package's likelihood YAML (required)
measurement: null       # optional measurement file replacing the YAML's
include_prior: false    # true: also add the YAML's prior densities (cobaya's params priors otherwise)
