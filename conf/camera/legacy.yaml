# OpenCV VideoCapture: decode into host memory, colour conversion, copy (LeRobot's OpenCV camera).
backend: legacy
