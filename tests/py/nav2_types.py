"""Nav2's FollowPath action and SpeedLimit, and ROS 2's CancelGoal service, registered in
PyPI `rosbags`' ROS 2 Jazzy type store, with the service and action types rosidl derives
from them (REP-2016: a service is {request_message, response_message, event_message}; an
action's goal, result and feedback become the SendGoal and GetResult services and the
FeedbackMessage). The definitions are those of ros-navigation/navigation2's `jazzy`
branch (nav2_msgs/action/FollowPath.action, nav2_msgs/msg/SpeedLimit.msg) and rcl_interfaces'
action_msgs/srv/CancelGoal.srv. Used by the Nav2 stand-in (`nav2_peer.py`) and the
wire test, which checks the Rust crate's hashes against these."""

from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.base import Nodetype

FOLLOW_PATH_GOAL = """nav_msgs/Path path
string controller_id
string goal_checker_id
string progress_checker_id
"""
FOLLOW_PATH_RESULT = """uint16 NONE=0
uint16 UNKNOWN=100
uint16 INVALID_CONTROLLER=101
uint16 TF_ERROR=102
uint16 INVALID_PATH=103
uint16 PATIENCE_EXCEEDED=104
uint16 FAILED_TO_MAKE_PROGRESS=105
uint16 NO_VALID_CONTROL=106
uint16 CONTROLLER_TIMED_OUT=107
std_msgs/Empty result
uint16 error_code
string error_msg
"""
FOLLOW_PATH_FEEDBACK = """float32 distance_to_goal
float32 speed
"""
SPEED_LIMIT = """std_msgs/Header header
bool percentage
float64 speed_limit
"""
CANCEL_GOAL_REQUEST = "action_msgs/GoalInfo goal_info\n"
CANCEL_GOAL_RESPONSE = """int8 ERROR_NONE=0
int8 ERROR_REJECTED=1
int8 ERROR_UNKNOWN_GOAL_ID=2
int8 ERROR_GOAL_TERMINATED=3
int8 return_code
action_msgs/GoalInfo[] goals_canceling
"""


def service(types, name, request, response):
    """The request, response, event and service types of service `name` (pkg/srv/Name or
    pkg/action/Name_SendGoal), as rosidl derives them."""
    short = name.rsplit('/', 1)[1]
    types[name + '_Request'] = request
    types[name + '_Response'] = response
    types[name + '_Event'] = (
        f"service_msgs/ServiceEventInfo info\n{short}_Request[<=1] request\n{short}_Response[<=1] response\n"
    )
    types[name] = (
        f"{short}_Request request_message\n{short}_Response response_message\n{short}_Event event_message\n"
    )


# rosbags 0.11.9 types ServiceEventInfo's `client_gid` as char[16]; rosidl hashes it as
# uint8[16]. With uint8 the service hash below is the one rmw_zenoh's design document
# shows for example_interfaces/srv/AddTwoInts (`e118de6b...`), checked by the wire test.
SERVICE_EVENT_INFO = """uint8 event_type
builtin_interfaces/Time stamp
uint8[16] client_gid
int64 sequence_number
"""


def _srv(name):
    """rosbags files every type under msg/ or action/: put a service's back under srv/."""
    return name.replace('/srv/msg/', '/srv/')


def _desc(d):
    if d[0] == Nodetype.NAME:
        return (d[0], _srv(d[1]))
    if d[0] in (Nodetype.ARRAY, Nodetype.SEQUENCE):
        return (d[0], (_desc(d[1][0]), d[1][1]))
    return d


def register(store, defs):
    """Registers `defs` (name: definition text) in `store`, services under srv/."""
    types = {}
    for name, text in defs.items():
        types.update(get_types_from_msg(text, name))
    store.register({_srv(k): (c, [(f, _desc(x)) for f, x in fs]) for k, (c, fs) in types.items()})


def typestore():
    """A Jazzy store with everything above registered."""
    store = get_typestore(Stores.ROS2_JAZZY)
    store.fielddefs.pop('service_msgs/msg/ServiceEventInfo')
    register(store, {'service_msgs/msg/ServiceEventInfo': SERVICE_EVENT_INFO})
    defs = {
        'nav2_msgs/msg/SpeedLimit': SPEED_LIMIT,
        'nav2_msgs/action/FollowPath_Goal': FOLLOW_PATH_GOAL,
        'nav2_msgs/action/FollowPath_Result': FOLLOW_PATH_RESULT,
        'nav2_msgs/action/FollowPath_Feedback': FOLLOW_PATH_FEEDBACK,
        'nav2_msgs/action/FollowPath_FeedbackMessage':
            'unique_identifier_msgs/UUID goal_id\nFollowPath_Feedback feedback\n',
    }
    service(defs, 'nav2_msgs/action/FollowPath_SendGoal',
            'unique_identifier_msgs/UUID goal_id\nFollowPath_Goal goal\n',
            'bool accepted\nbuiltin_interfaces/Time stamp\n')
    service(defs, 'nav2_msgs/action/FollowPath_GetResult',
            'unique_identifier_msgs/UUID goal_id\n', 'int8 status\nFollowPath_Result result\n')
    service(defs, 'action_msgs/srv/CancelGoal', CANCEL_GOAL_REQUEST, CANCEL_GOAL_RESPONSE)
    register(store, defs)
    return store


# The types the cleaner puts on or reads from the wire, by the name its hash is under.
WIRE = [
    'nav2_msgs/msg/SpeedLimit',
    'std_msgs/msg/Float32MultiArray',
    'action_msgs/msg/GoalStatusArray',
    'nav2_msgs/action/FollowPath_FeedbackMessage',
    'nav2_msgs/action/FollowPath_SendGoal',
    'nav2_msgs/action/FollowPath_GetResult',
    'action_msgs/srv/CancelGoal',
]

if __name__ == '__main__':
    store = typestore()
    for name in WIRE:
        print(name, store.hash_rihs01(name))
