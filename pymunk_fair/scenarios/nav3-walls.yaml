# Congestion setting (paper §4.4): nav3 plus two random walls (reference: mirrored at ±U(0.2,0.9)).
# Other paper variants are one override away: --set reward.variant=RA|OA|FA
name: nav3-walls
description: "3 agents, 3 goals, 3 obstacles and 2 random walls (congestion)"
world: {size: 2.0, dt: 0.1, substeps: 4, damping: 0.25, max_speed: 2.0, force: 5.0}
agents: {count: 3, radius: 0.05, mass: 1.0, min_spacing: 0.105, obstacle_clearance: 0.2}
goals: {count: 3, region_scale: 0.8, min_spacing: 0.12, obstacle_clearance: 0.2, threshold: 0.05}
obstacles: {count: 3, radius: 0.05, region_scale: 0.8}
observation: {sensing_radius: 1.0, ego_goals: 2, mode: dict}
reward:
  variant: FA+FR          # RA | OA | FA | FA+FR (paper §3.2.5)
  fairness_lambda: 1.0
  fairness_shift: 5.0
  fairness_epsilon: 1.0e-4
  goal_reward: 30.0
  collision_penalty: 30.0
  distance_scale: 1.0
collision: {agent_factor: 1.05, obstacle_factor: 2.0}
episode: {length: 25, finish_on: assigned}
walls: {random_count: 2, position: [0.2, 0.9], half_length: [0.1, 0.4], thickness: 0.1}
