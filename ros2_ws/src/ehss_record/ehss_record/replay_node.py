"""Node entry point (skeleton; the node is built by its own issue)."""
import sys


def main(argv: list[str] | None = None) -> int:
    """Start the node."""
    import rclpy
    from rclpy.node import Node

    rclpy.init(args=argv if argv is not None else sys.argv)
    node = Node('ehss_replay', namespace='/ehss')
    try:
        rclpy.spin(node)
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
