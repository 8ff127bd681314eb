"""The tuner node (``bmi_tuner``): a thin rclpy shell that pushes the gains of :mod:`bmi_tuner.source` to the
controllers. Run it with ``biped-tuner`` or ``python -m bmi_tuner_node [--ros-args --params-file FILE]``."""
