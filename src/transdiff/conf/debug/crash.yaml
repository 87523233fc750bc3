# @package _global_
# crash rehearsal: the process SIGKILLs itself at step 6, after last.ckpt was written at step 4;
# then `make resume RUN=<run dir>` must continue from there to the planned step
callbacks:
  last_checkpoint:
    every_n_train_steps: 4
  kill:
    _target_: transdiff.callbacks.fault.KillAtStep
    step: 6
