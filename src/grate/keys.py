"""Tensordict key names, defined once.

The observation emitted by :class:`grate.envs.ExplorationEnv` (shapes per env, ``N`` =
``max_nodes``, ``K`` = neighbour slots)::

    NODE_FEATURES    (N, F)  float32  robot-centred node features, F = 6, or 10 with the belief
                                      context (grate.envs.observation)
    NODE_POSITIONS   (N, 2)  float32  node (x, y) in pixels (0 where padded)
    NODE_MASK        (N,)    bool     True for real nodes (the first ``node_count`` rows)
    NEIGHBOURS       (N, K)  int16    node index of each neighbour slot (own index where padded)
    EDGE_MASK        (N, K)  bool     True where the neighbour slot holds a real edge
    CURRENT_NODE     (1,)    int64    index of the node the robot stands on
    NODE_COUNT       (1,)    int64    number of real nodes
    ROBOT_POSITION   (2,)    float32  robot (x, y) in pixels
    ACTION_MASK      (K,)    bool     EDGE_MASK[CURRENT_NODE]: the selectable slots
    TRAVEL_DISTANCE  (1,)    float32  pixels travelled since reset
    EXPLORED         (1,)    float32  fraction of the ground truth's free pixels seen
    MAP_INDEX        (1,)    int64    index of the map in its map set (generated: seed = map_seed + index)

The action ``ACTION`` is a neighbour-slot index in ``[0, K)``.
"""

#: Version of the node-feature layout above (1: absolute ``x/640, y/480``; 2: robot-centred),
#: recorded in every policy file so that a network is never fed features it was not trained on.
OBSERVATION_LAYOUT_VERSION = 2
#: The layout with the belief-context columns (``ObservationLayout(context=True)``, F = 10).
CONTEXT_LAYOUT_VERSION = 3
#: The layouts this grate emits (and so the policy files it reads).
EMITTED_LAYOUT_VERSIONS = (OBSERVATION_LAYOUT_VERSION, CONTEXT_LAYOUT_VERSION)

NODE_FEATURES = "node_features"
NODE_POSITIONS = "node_positions"
NODE_MASK = "node_mask"
NEIGHBOURS = "neighbours"
EDGE_MASK = "edge_mask"
CURRENT_NODE = "current_node"
NODE_COUNT = "node_count"
ROBOT_POSITION = "robot_position"
ACTION_MASK = "action_mask"
TRAVEL_DISTANCE = "travel_distance"
EXPLORED = "explored"
MAP_INDEX = "map_index"

ACTION = "action"
REWARD = "reward"
DONE = "done"
TERMINATED = "terminated"
TRUNCATED = "truncated"

# Written by policies.
LOGITS = "logits"
PROBS = "probs"
ACTION_VALUE = "action_value"

# Written by the training pipeline.
EXPERT_ACTION = "expert_action"  # the warm-start teacher's label of a state
EXPERT_PROBS = "expert_probs"  # the teacher's distribution over the K slots (soft label)
EXPERT_SCORES = "expert_scores"  # the teacher's score in [0, 1] of each of the K slots (1: its best)
EPISODE_REWARD = "episode_reward"  # the return so far (TorchRL RewardSum)
EPISODE_STEPS = "step_count"  # decision steps so far (TorchRL StepCounter)

# Written by the Kalman filter transform and the fusion module.
KALMAN_MEAN = "kalman_mean"
KALMAN_COVARIANCE = "kalman_covariance"
FUSED_PROBS = "fused_probs"

OBSERVATION_KEYS = (
    NODE_FEATURES,
    NODE_POSITIONS,
    NODE_MASK,
    NEIGHBOURS,
    EDGE_MASK,
    CURRENT_NODE,
    NODE_COUNT,
    ROBOT_POSITION,
    ACTION_MASK,
)

#: What the env reports about the episode besides the observation.
EPISODE_INFO_KEYS = (TRAVEL_DISTANCE, EXPLORED, MAP_INDEX)

#: Observation entries the networks read, in the order of their ``forward`` arguments.
GRAPH_IN_KEYS = (NODE_FEATURES, NEIGHBOURS, EDGE_MASK, CURRENT_NODE, NODE_COUNT, ACTION_MASK)

#: Observation entries a graph planner reads.
PLANNER_IN_KEYS = (NODE_FEATURES, NODE_POSITIONS, NODE_MASK, NEIGHBOURS, EDGE_MASK, CURRENT_NODE, NODE_COUNT, ACTION_MASK)

#: Root and ``"next"`` entries every stored transition keeps besides the observations.
TRANSITION_KEYS = (ACTION,)
NEXT_TRANSITION_KEYS = (REWARD, DONE, TERMINATED, TRUNCATED)
