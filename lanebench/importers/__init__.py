"""Turn data as users record it (ROS bags) into the recording-folder format, and back."""
