# BDPI hyperparameters for rl-zoo3 (python -m sb3_bdpi.train --algo bdpi --env ENV_ID).
# Every entry says where its values come from; docs/zoo.md has the table.
# "Seed paper": Plisnier et al. 2019, "Transfer Learning Across Simulated Robots With
# Different Sensors" (Section "Setup"). "ECML": Steckelmacher et al. 2019, arXiv 1903.04193.
# gamma is stated by neither paper: 0.99 everywhere (BDPI's default).

# Seed paper, proximity task: 16 critics, N_t 1, alpha 0.2, lambda 0.05, 20 epochs,
# minibatch 256, buffer 50,000, one hidden layer of 100 units, learning rate 1e-4.
# n_timesteps (200 episodes of 500 steps) is our choice: the paper does not state it.
EpuckProximity-v0: &seed-paper-proximity
  n_timesteps: !!float 1e5
  policy: 'MlpPolicy'
  learning_rate: !!float 1e-4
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
  critic_epochs: 20
  actor_epochs: 20
  policy_kwargs: "dict(net_arch=[100])"

# Seed paper, camera task without transfer: as proximity, with 1 epoch and learning rate
# 1e-6 (the paper's value; very small, it is what the paper reports). CnnPolicy = NatureCNN
# features (the zoo transposes the 48x64x3 images to channels first). The 50,000-image buffer
# takes about 0.9 GB. n_timesteps (400 episodes) is our choice.
EpuckCamera-v0:
  <<: *seed-paper-proximity
  n_timesteps: !!float 2e5
  policy: 'CnnPolicy'
  learning_rate: !!float 1e-6
  critic_epochs: 1
  actor_epochs: 1

# The seed paper's proximity settings with gamma 0.98 and a linear learning-rate schedule, both
# tuned by hand (docs/benchmarks.md, "Sample efficiency"). gamma: over 3 seeds x 10,000 steps,
# the evaluations from 5,000 steps on average 444 with 0.98 and 404 with 0.99. lin_1e-4 (the
# zoo's idiom: 1e-4 decaying linearly to 0 over the run's n_timesteps, critics and actor): over
# 3 seeds x 50,000 steps every seed reaches >= 475 at 3,500 steps, and the evaluations from
# 25,000 steps on average 454 over seeds; with a constant 1e-4, two of the same seeds drifted
# down to 159 and 289 by 50,000 (average 353 from 25,000 on). Keep the best model anyway (the
# zoo's --eval-freq does): one seed still plateaus at ~400-450.
# actor_update joint (BDPI's default; all critics' CPI targets from the same actor, fitted
# together once), written out because it was measured here: on the same 3 seeds x 50,000 steps
# the paper's sequential update's evaluations from 25,000 steps on average 407 against 454 (the
# sample-efficiency benchmark, bdpi-sequential), and it trains ~13% slower.
CartPole-v1:
  <<: *seed-paper-proximity
  n_timesteps: !!float 5e4
  gamma: 0.98
  learning_rate: lin_1e-4
  actor_update: joint

# ECML settings for LunarLander: 16 critics, N_t 4, 20 epochs, minibatch 256, learning rate
# 1e-4, hidden layer of 256 units. n_timesteps is our choice (about 1,000 episodes in ECML).
# actor_update joint (BDPI's default), not ECML's sequential update: it is what the
# sample-efficiency runs of this entry use (the mean training return of 3 seeds passes +150 at
# episode 80 and is 217 over episodes 291-300). One seed of the sequential update
# (bdpi-sequential in the sample-efficiency benchmark) learns more slowly over its first 79
# episodes (mean of episodes 70-79: -19 against +114).
LunarLander-v3:
  <<: *seed-paper-proximity
  n_timesteps: !!float 3e5
  n_critic_iterations: 4
  policy_kwargs: "dict(net_arch=[256])"
  actor_update: joint

# Untuned, to be tuned: the seed paper's proximity settings as they are.
Acrobot-v1:
  <<: *seed-paper-proximity
  n_timesteps: !!float 1e5

# Untuned, to be tuned: the seed paper's proximity settings as they are.
MountainCar-v0:
  <<: *seed-paper-proximity
  n_timesteps: !!float 1.2e5
