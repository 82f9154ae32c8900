# Trainer node parameters (docs/training.md).
# Defaults equal TrainerConfig in nodes/trainer.py (test/test_parameters.py keeps them
# equal); nested keys are the dotted parameter names. (live): applied while running
# (ros2 param set); every other parameter is read-only.
trainer:
  ros__parameters:
    # dataset directory the dataset_writer fills
    data_root: ~/robopocket_data
    # checkpoint to finetune from (robopocket train output)
    base_checkpoint: ''
    # where the trainer keeps its resume state; empty: <data_root>/trainer
    state_dir: ''
    # torch CPU threads for training (0: torch default)
    torch_threads: 1
    # how much lower the training thread runs than the rest of the node (a Linux nice increment): inference, the bridge and the writer come first on a shared workstation; 0: same priority
    nice: 10
    # when the writer's episodes are mirrored from another host: seconds between tries while it is unreachable
    mirror_retry_s: 2.0
    # file holding the token of the writer's episode server (its serve.token_file); '': none
    mirror_token_file: ''
    # the writer's certificate (its serve.tls_cert) to trust for an https episode server; '': the system's certificate authorities
    mirror_ca_file: ''
    online:
      # samples per finetuning batch
      batch_size: 32
      # share of each batch drawn from online corrections (the rest: demos)
      online_fraction: 0.5
      # constant learning rate of the U-Net
      lr: 0.0001
      # constant learning rate of the image encoder
      encoder_lr: 1.0e-05
      # publish new weights every this many steps (live)
      sync_every: 100
      # after a new correction joins the pool, publish once this many steps trained on it (then every sync_every again); 0: only every sync_every (live)
      sync_after_new: 10
      # seed of the batch sampler
      seed: 0
      # how often to rescan the dataset index (s) (live)
      rescan_s: 10.0
      # train only on episodes of this task; empty: all tasks
      task: ''
      # train only on episodes labelled with this outcome (success, failure; none: unlabelled ones); empty: any
      outcome: ''
      # train only on episodes carrying all of these tags; empty: any
      tags: []
      # torch device: cpu, cuda or auto
      device: cpu
      # stop finetuning at this step (after publishing it); 0: never (live)
      max_steps: 0
      # pause between steps while an inference node runs or holds queries (/inference/busy): foresight first (live)
      yield_to_inference: false
      # longest pause before the next step while inference stays busy, so training never starves (s) (live)
      yield_max_s: 0.5
