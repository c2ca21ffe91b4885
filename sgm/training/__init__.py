"""Training: ``train(cfg)`` (the one path of sgm-train, the tests and the sweeps), the
LightningModule that trains (``module``), the losses, the config checks, weights-only starts
(``init_from``) and the quick evaluation at every validation (``quick_eval``)."""
