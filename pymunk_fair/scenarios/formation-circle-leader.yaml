# Leader-follower: agent 0 is a scripted leader (its actions are ignored) driven on a circle of
# radius 0.3 around the point where it was placed, one turn in 15 s; it is landmark 0, and the
# 3 other agents keep a circle of radius 0.3 around it. The leader takes no slot and is left
# out of the reward, the fairness and the metrics (docs/formations.md, "Moving landmarks").
name: formation-circle-leader
description: "3 followers keep a circle of radius 0.3 around a scripted leader agent (FA+FR)"
world: {size: 2.0, dt: 0.1, substeps: 4, damping: 0.25, max_speed: 2.0, force: 5.0}
agents: {count: 4, radius: 0.05, mass: 1.0, min_spacing: 0.105, obstacle_clearance: 0.2}
goals: {threshold: 0.05}
obstacles: {count: 0}
formation:
  shape: circle
  radius: 0.3
  phase: agents
  tolerance: 0.1
  landmark_region_scale: 0.25
  landmark_motion: {kind: leader, agent: 0, path: circular, radius: 0.3, period: 15.0}
observation: {sensing_radius: 1.0, ego_goals: 2, mode: dict, formation_target: assigned}
reward: {variant: FA+FR, fairness_lambda: 1.0, fairness_shift: 5.0, goal_reward: 30.0, collision_penalty: 30.0}
episode: {length: 60, finish_on: assigned}
