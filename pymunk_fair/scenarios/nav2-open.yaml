# A trivial coverage task for smoke and learning tests: 2 agents, 2 goals, no obstacles.
# Fair assignment without the fairness reward (FA): with two agents F is very noisy.
name: nav2-open
description: "2 agents cover 2 goals in an open [-1, 1]^2 arena (learning smoke test)"
agents: {count: 2}
goals: {count: 2}
obstacles: {count: 0}
reward: {variant: FA}
episode: {length: 25}
train:
  total_steps: 200000
  num_envs: 32
  learning_rate: 0.002
  epochs: 4
  minibatches: 4
  torch_threads: 1
  eval_every: 25
  eval_episodes: 100
  checkpoint_every: 25
