std_msgs/Header header
RangeBearing[] observations
