# The deployment profile: a camera-only e-puck that drives the room alone, learned in the lab
# with transfer from a proximity-sensor advisor (acting and learning time), its critics reading
# the proximity readings (privileged critics: only the actor, on the camera, is deployed). The same
# values as sb3_bdpi.CAMERA_SETTINGS and CAMERA_FRAME_STACK. Evidence: docs/results.md, "Can the
# student outgrow its teacher?": over 10 test seeds (2-6, 13-17), deployed alone (greedy, no
# advisor) on the 10 fixed start poses it scores 241.0 +- 24.1 (3 poses of 100 below 0; seeds 2-6
# alone 262.6, 13-17 alone 219.4), above behaviour cloning (213.2 +- 24.8, 5 of 100) and DAgger
# (205.6 +- 32.4, 5 of 100) of the same teacher on one frame, within the noise of them on the
# same 4 frames (227.3 +- 22.5 and 221.9 +- 19.6), 13% below the teacher itself (the controller:
# 276.4 greedy, 264.9 sampled); on 20 unseen poses (env seeds 3000-3019) 206.2 +- 28.5, 15 of 200
# below 0, level with behaviour cloning (203.5). With critics on the frames (the previous
# profile) it scored 227.4 +- 47.0 over 5 seeds (1 of 50 below 0).
#   python -m sb3_bdpi.train --algo bdpi --env EpuckCamera-v0 --conf-file bdpi_camera_deploy
#   python benchmarks/deployed_actions.py logs/bdpi/EpuckCamera-v0_1/EpuckCamera-v0.zip
# Default advisor: the env package's scripted Braitenberg controller (276 deployed greedy on the
# 10 fixed poses), like the other camera configurations; a trained source instead (its final
# model: the experiment's final models deployed better than its best models, docs/results.md):
#   -params advisor:"'logs/bdpi/EpuckProximity-v0_1/EpuckProximity-v0.zip'"
# (with the experiment's learned sources privileged critics deployed worse, 187.5 against 209.8
# over seeds 0-2: add -params critic_obs_key:None critic_epochs:1 for critics on the frames)
EpuckCamera-v0:
  # Budget: 10,000 steps (20 episodes), 7-9 min beside another run on 2 cores (2026-12-24; up
  # to 5x that on slower or busier days). Chosen with critics on the frames on other poses (env
  # seeds 2000-2009, seeds 0 and 1): 210.8 at 10,000 against 209.4 at 15,000, the cheaper one.
  n_timesteps: 10000
  # The last 4 frames (the zoo stacks them with VecFrameStack): one frame does not show the
  # robot's motion (its wheel speeds), which decides whether to brake or turn near a wall. Seed
  # 12, selection poses, 10,000 steps: 171.7 stacked against 102.5 with one frame; the pose that
  # defeated every one-frame policy (-248 to -268) it drives from (223). Costs 0.55x the speed.
  frame_stack: 4
  # CnnPolicy's defaults: RobotCameraCNN (the actor's) on the env's 64x48 frames, critic_sampling
  # 'auto' -> 'bootstrap' (one minibatch, a bootstrap resample per critic: each frame through the
  # actor's CNN once). Speed: docs/benchmarks.md, "Stacked camera frames".
  # Resolution: the env's default 64x48 RGB (no env_kwargs); 16x12 loses what a supervised probe
  # reads from 64x48 frames (69% against 77% of the controller's actions, docs/results.md).
  # The env's 56-degree camera (the real e-puck's): a 120-degree one (--env-kwargs camera_fov:120,
  # a changed problem) lifts the imitations (DAgger 257.4 over 10 seeds) but not this profile
  # (233.0 against 241.0 over its 10 test seeds, fixed poses; docs/results.md, "A wider camera").
  policy: 'CnnPolicy'
  # The paper's hidden layer of 100, and separate actor and critic encoders: one shared encoder
  # (share_features_extractor=True, 1.58x the speed over whole runs) deployed at 76.8 against
  # 271.4 on the fixed poses (seed 0) and 159.1 against 171.7 on the selection poses (seed 12).
  policy_kwargs: "dict(net_arch=[100])"
  # 1e-4 (100x the paper's camera rate): the paper's 1e-6 at 1 epoch moves the actor too little
  # within any CPU budget here (all 12 camera policies of the experiment drove forward everywhere).
  learning_rate: !!float 1e-4
  # Privileged critics: the critics read the 8 proximity readings of info["proximity"] (an MLP)
  # instead of the frames, since only the actor is deployed. Camera critics' greedy action was
  # "accelerate both" in 95-100% of the probe states (the proximity sources' critics turn or
  # brake in 25-35% of them): they had learned nothing of the walls, and the student
  # could only follow its teacher. On the selection poses (seeds 1 and 12, 10,000 steps): 182.2
  # with 1 critic epoch, 220.9 with the paper's proximity epochs (20), against 170.8 for camera
  # critics; their critics then turn in 17-24% of the probe states. Test seeds 2-6, fixed poses:
  # 262.6, and 241.0 over 10 (above). The step: 1.66-1.83x that of critics on the frames
  # (bench_camera.py, alone).
  critic_obs_key: 'proximity'
  critic_epochs: 20
  # No image_shift (DrQ's random shifts of the replayed frames): 4 pixels scored 22.2 below this
  # profile over 4 paired selection seeds (1, 12, 18, 19), 6 of 40 poses below 0 against 2.
  # The paper's camera epochs for the actor: 1 per step.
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
  # The Braitenberg controller, though epuck_gym:WheelAwareController (advisor_obs_key
  # 'proximity_and_wheels') drives better alone (296.9 on the fixed poses): as this profile's
  # teacher its students scored 181.4 against 220.9 on the selection poses (seeds 1 and 12). With
  # a camera robot that also reads its wheel speeds (--env-kwargs observe_wheel_speeds:True,
  # policy MultiInputPolicy: another robot) that teacher's students score 237.4 fixed / 229.2
  # held-out over the 10 test seeds, 4 of 300 starts below 0 (this profile: 241.0 / 206.2, 18).
  advisor: 'epuck_gym:BraitenbergController'
  advisor_obs_key: 'proximity'
  acting_advice: True
  # tl, measured on seed 0 at 15,000 steps, deployed greedy on 10 fixed poses (always forward
  # 44.1): tl 0.01 (the paper's) 44.1, it drives forward everywhere; tl 0.3: 179.9; tl 0.5: 201.2
  # (seeds 1 and 2 at tl 0.5: 222.8 and 222.1). Larger values were not measured. Any tl above
  # 0.053 (= lambda / (1 - lambda)) keeps the controller's action greedy wherever the critics
  # disagree (docs/transfer.md); with privileged critics, selection poses, seeds 1 and 12: tl 0.03
  # 177.3 at 15,000 steps, tl fading 0.5 -> 0.125 over 15,000 steps 236.7 there but 229.0 on the
  # test seeds 2-6 (3 of 50 poses below 0), a longer budget at 0.5 (20,000 steps) 209.0.
  learning_advice: 0.5
  # Half the episodes (drawn at each episode's start) act without advice, so that the buffer
  # holds the student's own mistakes near walls, as DAgger's does. Seed 12 (where the
  # always-advised profile scored 47.8 on the fixed poses), selection poses, one frame, 15,000
  # steps: 168.3; fading advice instead ([1, 0] of the episodes, tl [0.5, 0.1]) 164.2. With 4
  # frames at 10,000 steps: 171.7 with the half, 134.9 fading.
  advised_episodes: 0.5
