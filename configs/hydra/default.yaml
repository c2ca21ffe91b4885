# The Hydra runtime shared by every sgm command (data.yaml, eval.yaml, fig7.yaml and train.yaml
# include it): no output folder of Hydra's own and the working directory kept. train.yaml puts
# its run_dir, .hydra and the multirun layout on top; the one-shot commands log to stdout.
run:
  dir: .
output_subdir: null
job:
  chdir: false
