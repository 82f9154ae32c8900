"""The frame contract on ROS: what a phone frame is once the bridge has published it.

One place owns the topic names and message conventions (:mod:`.topics`), the decoders that
read those messages from rclpy and from rosbags alike (:mod:`.decode`) and the join that
puts a frame's messages back together (:mod:`.join`). docs/topics.md describes it.
"""
