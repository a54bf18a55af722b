"""The ROS 2 layer: the ``egoreg_localizer`` node (:mod:`.node`, the only module that needs
rclpy at import), its registration worker and status (:mod:`.worker`, :mod:`.status`, no
ROS), message conversions (:mod:`.conversions`), the bag player (:mod:`.player`) and the
DDS replay harness of the tests and benchmarks (:mod:`.harness`)."""
