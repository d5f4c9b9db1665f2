"""Signal processing on the sample streams (no rclpy): decimation, wheels, KPIs."""
