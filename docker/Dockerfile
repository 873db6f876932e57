# cdpr_fk on ROS 2 Jazzy (official image). Build from the repository root:
#   docker build -f docker/Dockerfile -t cdpr_fk .
#   docker run --rm --net=host cdpr_fk                       # fk_node in /cdpr
#   docker run --rm --net=host -v $PWD/recordings:/data cdpr_fk \
#       ros2 run cdpr_fk replay_node --ros-args -p bag:=/data/default.mcap
FROM ros:jazzy

SHELL ["/bin/bash", "-c"]

# numpy/scipy/yaml/matplotlib/numba from Ubuntu; rosbags is not packaged -> pip
# (what rosdep key python3-rosbags-pip installs).
RUN apt-get update \
 && apt-get install -y --no-install-recommends \
      python3-numpy python3-scipy python3-yaml python3-matplotlib python3-numba python3-pip \
      ros-jazzy-diagnostic-msgs ros-jazzy-rosgraph-msgs \
 && pip3 install --no-cache-dir --break-system-packages rosbags==0.11.9 \
 && rm -rf /var/lib/apt/lists/*

WORKDIR /ws
COPY cdpr_msgs_py /ws/src/cdpr_msgs_py
COPY cdpr_fk /ws/src/cdpr_fk
COPY cdpr_fk/config /ws/config

RUN source /opt/ros/jazzy/setup.bash \
 && colcon build --event-handlers console_direct- \
 && rm -rf build log \
 && source /ws/install/setup.bash \
 && python3 -c "from cdpr_fk.solvers import warm_up; print(f'numba kernels compiled in {warm_up():.1f} s')"

# Source the workspace for every command (ros2 run, ros2 launch, bash).
RUN sed -i 's|exec "\$@"|source /ws/install/setup.bash\nexec "$@"|' /ros_entrypoint.sh \
 && echo 'source /ws/install/setup.bash' >> /root/.bashrc

ENV RMW_IMPLEMENTATION=rmw_fastrtps_cpp
CMD ["ros2", "run", "cdpr_fk", "fk_node", "--ros-args", "-r", "__ns:=/cdpr", "--params-file", "/ws/config/fk_node.yaml"]
