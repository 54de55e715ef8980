"""``ksztri demo``: the whole analysis chained through the package's own commands
(``docs/demo.md``)."""
