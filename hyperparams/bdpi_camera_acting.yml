# BDPI on EpuckCamera-v0 with transfer from a proximity-sensor advisor,
# at acting time only (the paper's "act1-learn0.0").
#   python -m sb3_bdpi.train --algo bdpi --env EpuckCamera-v0 --conf-file bdpi_camera_acting
# The advisor reads info["proximity"] (advisor_obs_key) while the learner sees only images.
# The default advisor is the env package's scripted Braitenberg controller. To transfer from
# a BDPI agent trained on EpuckProximity-v0 instead, point it at that agent's zip:
#   python -m sb3_bdpi.train --algo bdpi --env EpuckCamera-v0 --conf-file bdpi_camera_acting \
#     -params advisor:"'logs/bdpi/EpuckProximity-v0_1/best_model.zip'"
# (or advisor:"dict(path='logs/.../best_model.zip', temperature=1.0)").
# Other settings: the seed paper's camera settings, as EpuckCamera-v0 in bdpi.yml.
EpuckCamera-v0:
  n_timesteps: !!float 2e5
  policy: 'CnnPolicy'
  learning_rate: !!float 1e-6
  buffer_size: 50000
  learning_starts: 256
  batch_size: 256
  gamma: 0.99
  train_freq: 1
  gradient_steps: 1
  n_critics: 16
  n_critic_iterations: 1
  critic_alpha: 0.2
  actor_lambda: 0.05
  critic_epochs: 1
  actor_epochs: 1
  policy_kwargs: "dict(net_arch=[100])"
  advisor: 'epuck_gym:BraitenbergController'
  advisor_obs_key: 'proximity'
  acting_advice: True
  learning_advice: 0.0
