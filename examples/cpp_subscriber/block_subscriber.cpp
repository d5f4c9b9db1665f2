// Minimal rclcpp client of the crank_sim block streams (see ../block_subscriber.py).
//
// Subscribes to <ns>/angular_displacement (std_msgs/Float64MultiArray) and the
// latched <ns>/time_reference (std_msgs/Int64), reads the column names from
// layout.dim[1].label and prints, per block, the absolute time of the first
// sample (epoch + t) and the last value of every column.
//
//   layout.dim[0]: label "sample", size N, stride N*C
//   layout.dim[1]: label "t,phi_L,phi_P,...", size C, stride C
//   data[i*C + j] = column j of row i

#include <cstdint>
#include <memory>
#include <sstream>
#include <string>
#include <vector>

#include "rclcpp/rclcpp.hpp"
#include "std_msgs/msg/float64_multi_array.hpp"
#include "std_msgs/msg/int64.hpp"

namespace
{
std::vector<std::string> split(const std::string & text)
{
  std::vector<std::string> out;
  std::stringstream ss(text);
  std::string item;
  while (std::getline(ss, item, ',')) {
    out.push_back(item);
  }
  return out;
}
}  // namespace

class BlockSubscriber : public rclcpp::Node
{
public:
  BlockSubscriber()
  : Node("crank_block_subscriber_cpp")
  {
    const auto ns = declare_parameter<std::string>("crank_ns", "/crank");
    epoch_sub_ = create_subscription<std_msgs::msg::Int64>(
      ns + "/time_reference", rclcpp::QoS(1).reliable().transient_local(),
      [this](const std_msgs::msg::Int64 & msg) {epoch_ns_ = msg.data;});
    block_sub_ = create_subscription<std_msgs::msg::Float64MultiArray>(
      ns + "/angular_displacement", rclcpp::QoS(100).reliable(),
      [this](const std_msgs::msg::Float64MultiArray & msg) {on_block(msg);});
  }

private:
  void on_block(const std_msgs::msg::Float64MultiArray & msg)
  {
    const auto & dim = msg.layout.dim;
    if (dim.size() != 2 || dim[0].label != "sample") {
      RCLCPP_WARN(get_logger(), "not a crank_sim block");
      return;
    }
    const auto columns = split(dim[1].label);
    const std::size_t n = dim[0].size, c = dim[1].size, off = msg.layout.data_offset;
    if (columns.size() != c || msg.data.size() < off + n * c || n == 0) {
      RCLCPP_WARN(get_logger(), "layout mismatch");
      return;
    }
    const double t0 = msg.data[off];  // column t of row 0: s since the stream epoch
    std::ostringstream line;
    line.precision(9);
    line << "t_abs " << (epoch_ns_ / 1000000000) << " s + " << (epoch_ns_ % 1000000000) * 1e-9 + t0
         << " s;";
    for (std::size_t j = 1; j < c; ++j) {
      line << " " << columns[j] << "=" << msg.data[off + (n - 1) * c + j];
    }
    RCLCPP_INFO(get_logger(), "%s", line.str().c_str());
  }

  std::int64_t epoch_ns_ = 0;
  rclcpp::Subscription<std_msgs::msg::Int64>::SharedPtr epoch_sub_;
  rclcpp::Subscription<std_msgs::msg::Float64MultiArray>::SharedPtr block_sub_;
};

int main(int argc, char ** argv)
{
  rclcpp::init(argc, argv);
  rclcpp::spin(std::make_shared<BlockSubscriber>());
  rclcpp::shutdown();
  return 0;
}
