"""causalvad.engine: the run config and presets, training (single process and torchrun DDP),
checkpoints, inference, profiling and the dictionary pipeline (stage 1 of SCIS from a checkpoint).

  run_config.py          RunConfig: model.*, train.*, scis.* keys; presets; saved run configs
  config.py              TrainConfig (the paper's optimiser and schedule)
  build.py               a run config -> VAD or SparseDrive (+ SCIS at its sites), its loss and groups
  train.py               the training loop; checkpoint.py, resume.py, selection.py, schedule.py around it
  inference.py           a trained run -> predictions; temporal_queue.py for VAD's BEV queue
  dictionary_pipeline.py stage 1 from a checkpoint and a store
  profile.py             parameters by stage and forward latency

Imports: world/ (the pairs folder, for the interventional control), scis/, model/ (and model/sparse/),
data/ and the base floor.
"""
