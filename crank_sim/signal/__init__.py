"""Signal processing on the sample streams (no rclpy): decimation, wheel edges, KPIs."""
