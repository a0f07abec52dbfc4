# The deployment profile: a camera-only e-puck that drives the room alone, learned in the lab
# with transfer from a proximity-sensor advisor (acting and learning time). The same values as
# sb3_bdpi.CAMERA_SETTINGS. Evidence: docs/results.md, "The camera policy deployed alone":
# over 3 seeds, deployed alone (greedy, no advisor) on 10 fixed start poses it scores
# 215.4 +- 30.5 and turns or brakes in 33% of probe states; the same settings without an
# advisor 44.1 (always forward); the scripted controller 268.6; imitation of it 206.1. Seeds 7,
# 11 and 12 (issue #26): 220.1, 149.5, 47.8 (0, 1, 3 poses below 0): 177 over the six seeds.
#   python -m sb3_bdpi.train --algo bdpi --env EpuckCamera-v0 --conf-file bdpi_camera_deploy
#   python benchmarks/deployed_actions.py logs/bdpi/EpuckCamera-v0_1/EpuckCamera-v0.zip
# Default advisor: the env package's scripted Braitenberg controller (276 deployed greedy on the
# 10 fixed poses), like the other camera configurations; a trained source instead (its final
# model: the experiment's final models deployed better than its best models, docs/results.md):
#   -params advisor:"'logs/bdpi/EpuckProximity-v0_1/EpuckProximity-v0.zip'"
# With such BDPI sources (217.7 +- 88.1) and 10,000 steps the camera policy scores 132.2 +- 53.9
# alone (python -m sb3_bdpi.experiments.paper, setting "both").
EpuckCamera-v0:
  # Budget: 15,000 steps (30 episodes), ~23 min alone on 2 cores, ~45 min beside another run.
  # All measured runs used it. At 5,000 steps seeds 1 and 2 scored 156 and 178 on 5 of the
  # poses, at 2,500 seed 1 scored -2: shorter budgets were not tried for the profile.
  n_timesteps: 15000
  # CnnPolicy's defaults: RobotCameraCNN on the env's 64x48 frames, critic_sampling 'auto' ->
  # 'bootstrap' (one minibatch, a bootstrap resample per critic): ~15-23 env steps/s at these
  # settings, against 1.2 with independent minibatches and 0.4 with NatureCNN.
  # Resolution: the env's default 64x48 RGB (no env_kwargs); 16x12 loses what a supervised probe
  # reads from 64x48 frames (69% against 77% of the controller's actions, docs/results.md).
  policy: 'CnnPolicy'
  policy_kwargs: "dict(net_arch=[100])"  # the paper's hidden layer of 100
  # 1e-4 (100x the paper's camera rate): the paper's 1e-6 at 1 epoch moves the actor too little
  # within any CPU budget here (all 12 camera policies of the experiment drove forward everywhere).
  learning_rate: !!float 1e-4
  # The paper's camera epochs: 1 per step for critics and actor.
  critic_epochs: 1
  actor_epochs: 1
  # The paper's ensemble and minibatch.
  n_critics: 16
  batch_size: 256
  buffer_size: 50000
  learning_starts: 256
  gamma: 0.99
  train_freq: 1
  gradient_steps: 1
  n_critic_iterations: 1
  critic_alpha: 0.2
  actor_lambda: 0.05
  advisor: 'epuck_gym:BraitenbergController'
  advisor_obs_key: 'proximity'
  acting_advice: True
  # tl, measured on seed 0 at 15,000 steps, deployed greedy on 10 fixed poses (always forward
  # 44.1): tl 0.01 (the paper's) 44.1, it drives forward everywhere; tl 0.3: 179.9; tl 0.5: 201.2
  # (seeds 1 and 2 at tl 0.5: 222.8 and 222.1). Larger values were not measured.
  learning_advice: 0.5
