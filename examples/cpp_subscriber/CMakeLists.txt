# Minimal rclcpp client of the crank_sim streams. On a ROS 2 install:
#   source /opt/ros/<distro>/setup.bash
#   cmake -S examples/cpp_subscriber -B build/cpp_subscriber && cmake --build build/cpp_subscriber
#   ./build/cpp_subscriber/crank_block_subscriber
cmake_minimum_required(VERSION 3.16)
project(crank_block_subscriber CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)

find_package(rclcpp REQUIRED)
find_package(std_msgs REQUIRED)

add_executable(crank_block_subscriber block_subscriber.cpp)
target_link_libraries(crank_block_subscriber
  rclcpp::rclcpp
  ${std_msgs_TARGETS})
