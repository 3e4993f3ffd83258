# Moving formation: 3 agents keep a circle of radius 0.35 around a landmark that itself circles
# (radius 0.25, one turn in 12 s) around the point where it was placed. The expected positions
# move with the landmark at every step, so no agent finishes: success is being on a slot now
# (min-sum assignment), and the episode metrics add tracking_error and tracking_error_final
# (docs/formations.md, "Moving landmarks").
name: formation-circle-moving
description: "3 agents keep a circle of radius 0.35 around a landmark moving on a circle (FA+FR)"
world: {size: 2.0, dt: 0.1, substeps: 4, damping: 0.25, max_speed: 2.0, force: 5.0}
agents: {count: 3, radius: 0.05, mass: 1.0, min_spacing: 0.105, obstacle_clearance: 0.2}
goals: {threshold: 0.05}
obstacles: {count: 0}
formation:
  shape: circle
  radius: 0.35
  phase: agents
  tolerance: 0.1
  landmark_region_scale: 0.25
  landmark_motion: {kind: circular, radius: 0.25, period: 12.0}
observation: {sensing_radius: 1.0, ego_goals: 2, mode: dict, formation_target: assigned}
reward: {variant: FA+FR, fairness_lambda: 1.0, fairness_shift: 5.0, goal_reward: 30.0, collision_penalty: 30.0}
episode: {length: 60, finish_on: assigned}
