# Lightning's RichProgressBar (needs the rich package: pip install rich; it is in the dev extra)
# in place of the default tqdm bar; keep trainer.enable_progress_bar=true.
rich_progress_bar:
  _target_: lightning.pytorch.callbacks.RichProgressBar
