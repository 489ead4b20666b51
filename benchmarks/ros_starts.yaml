# Start poses (x, y) in metres in each map's frame for the map_server maps of
# ../shared/maps/ros (navigation2's nav2_bringup maps); the sidecar file of `grate-eval
# maps.dir=../shared/maps/ros maps.starts=benchmarks/ros_starts.yaml`.
# depot: the open hall west of the shelves, 3 m from the west wall, mid-height.
depot: [3.0, 7.5]
# warehouse: the map frame's origin, in the middle aisle between the pillars.
warehouse: [0.0, 0.0]
# tb3_sandbox: the TurtleBot3 sandbox spawn pose of the navigation2 examples, west of the pillars.
tb3_sandbox: [-2.0, -0.5]
