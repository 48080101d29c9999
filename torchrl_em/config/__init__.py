"""Configuration: every setting declared once (:mod:`~torchrl_em.config.schema`) and the
presets, data files validated against it (:mod:`~torchrl_em.config.presets`)."""
