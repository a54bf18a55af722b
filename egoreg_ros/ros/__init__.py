"""The ROS 2 layer: the ``egoreg_localizer`` node (:mod:`.node`, class ``LocalizerNode``, the only
module that needs rclpy at import), its registration worker and status (:mod:`.worker`,
:mod:`.status`, no ROS), message conversions (:mod:`.conversions`), the middleware profile the
package ships (:mod:`.dds`), the bag player (:mod:`.player`) and the DDS replay harness of the
tests and benchmarks (:mod:`.harness`). The launch file is ``launch/localizer.launch.py``."""
