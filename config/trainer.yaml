# Trainer node parameters (docs/training.md). Defaults equal TrainerConfig in
# nodes/trainer.py; test/test_parameters.py keeps them equal.
trainer:
  ros__parameters:
    # dataset directory the dataset_writer fills
    data_root: '~/robopocket_data'
    # checkpoint to finetune from (robopocket train output)
    base_checkpoint: ''
    # where the trainer keeps its resume state; empty: <data_root>/trainer
    state_dir: ''
    # publish new weights every this many steps
    sync_every: 100
    # samples per finetuning batch
    batch_size: 32
    # share of each batch drawn from online corrections (the rest: demos)
    online_fraction: 0.5
    # constant learning rate of the U-Net
    lr: 0.0001
    # constant learning rate of the image encoder
    encoder_lr: 1.0e-05
    # train only on episodes of this task; empty: all tasks
    task: ''
    # how often to rescan the dataset index (s)
    rescan_s: 10.0
    # stop finetuning at this step (after publishing it); 0: never
    max_steps: 0
    # torch device: cpu, cuda or auto
    device: 'cpu'
    # torch CPU threads for training (0: torch default)
    torch_threads: 1
    # seed of the batch sampler
    seed: 0
