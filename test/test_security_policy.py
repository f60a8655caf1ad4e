"""security/orthocal.policy.xml: sros2's policy format, and what the real nodes use.

The Fast DDS in these wheels has no security plugins, so the policy cannot be enforced here;
this checks that it is well formed (the element and attribute structure of sros2's
policy.xsd, format 0.2.0) and that every topic and service each node uses, as the ROS graph
reports it, is allowed in that node's profile, and nothing more.
"""
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

rclpy = pytest.importorskip("rclpy")
from rclpy.parameter import Parameter  # noqa: E402

pytestmark = pytest.mark.ros

POLICY = Path(__file__).resolve().parent.parent / "security" / "orthocal.policy.xml"
NS = "/orthocal"
ENCLAVES = ("encoder_sim", "camera_sim", "board_detector", "planner", "calibrator",
            "visualizer", "bag_replay")
# policy.xsd: element -> (required attrs, optional attrs {name: allowed values or None},
#                         allowed children, min children)
RULE = ("ALLOW", "DENY")
SCHEMA = {
    "policy": ({"version"}, {}, {"enclaves"}, 1),
    "enclaves": (set(), {}, {"enclave"}, 1),
    "enclave": ({"path"}, {}, {"profiles"}, 1),
    "profiles": (set(), {"type": None}, {"profile", "metadata"}, 1),
    "profile": ({"ns", "node"}, {}, {"topics", "services", "actions"}, 0),
    "topics": (set(), {"publish": RULE, "subscribe": RULE}, {"topic"}, 1),
    "services": (set(), {"reply": RULE, "request": RULE}, {"service"}, 1),
    "actions": (set(), {"call": RULE, "execute": RULE}, {"action"}, 1),
    "topic": (set(), {}, set(), 0),
    "service": (set(), {}, set(), 0),
    "action": (set(), {}, set(), 0),
}
# what every rclpy node uses, as sros2's common/node.xml allows it (plus Jazzy's
# get_type_description service)
COMMON_PUB = {"/rosout", "/parameter_events"}
COMMON_SUB = {"/clock", "/parameter_events"}
NODE_SERVICES = ("describe_parameters", "get_parameter_types", "get_parameters",
                 "get_type_description", "list_parameters", "set_parameters",
                 "set_parameters_atomically")


def check_structure(el, path="policy"):
    required, optional, children, min_children = SCHEMA[el.tag]
    attrs = set(el.attrib)
    assert required <= attrs, f"{path}: missing {required - attrs}"
    assert attrs <= required | set(optional), f"{path}: unknown {attrs - required - set(optional)}"
    for name, allowed in optional.items():
        if name in el.attrib and allowed:
            assert el.attrib[name] in allowed, f"{path}@{name}={el.attrib[name]}"
    kids = list(el)
    assert len(kids) >= min_children, f"{path}: needs {min_children} child(ren)"
    assert {k.tag for k in kids} <= children, f"{path}: unexpected {[k.tag for k in kids]}"
    if el.tag in ("topic", "service", "action"):
        assert el.text and el.text.strip() and el.text.strip().startswith("/"), path
    if el.tag in ("topics", "services", "actions"):
        assert set(el.attrib) & set(optional), f"{path}: allows nothing"
    if el.tag == "profiles":
        tags = [k.tag for k in kids]
        assert tags.count("metadata") <= 1 and tags[0] == "profile"
    for k in kids:
        check_structure(k, f"{path}/{k.tag}")


# an action as the graph shows it: its services and its topics (rcl_action's hidden names);
# the server replies and publishes, the client requests and subscribes
ACTION_SERVICES = ("_action/send_goal", "_action/cancel_goal", "_action/get_result")
ACTION_TOPICS = ("_action/feedback", "_action/status")
ACTION_RULES = {"execute": ("reply", "publish"), "call": ("request", "subscribe")}


def load_policy():
    root = ET.parse(POLICY).getroot()
    assert root.tag == "policy" and root.attrib["version"] == "0.2.0"
    check_structure(root)
    out = {}
    for enclave in root.iter("enclave"):
        (profile,) = enclave.iter("profile")
        rules = {k: set() for k in ("publish", "subscribe", "reply", "request", "actions")}
        for group in profile:
            for key, value in group.attrib.items():
                if value == "ALLOW" and key in ACTION_RULES:
                    services, topics = ACTION_RULES[key]
                    for a in (e.text.strip() for e in group):
                        rules[services] |= {f"{a}/{n}" for n in ACTION_SERVICES}
                        rules[topics] |= {f"{a}/{n}" for n in ACTION_TOPICS}
                        rules["actions"].add(a)
                elif value == "ALLOW":
                    rules[key] |= {e.text.strip() for e in group}
        out[enclave.attrib["path"]] = (profile.attrib["ns"], profile.attrib["node"], rules)
    return out


def test_policy_is_well_formed_with_one_enclave_per_node():
    policy = load_policy()
    assert sorted(policy) == sorted(f"{NS}/{n}" for n in ENCLAVES)
    for path, (ns, node, rules) in policy.items():
        assert path.endswith("/" + node)
        fq = f"{ns.rstrip('/')}/{node}"
        assert {f"{fq}/{s}" for s in NODE_SERVICES} <= rules["reply"]
        assert COMMON_PUB <= rules["publish"] and COMMON_SUB <= rules["subscribe"]
        # no node calls a service of another, but for an action's
        assert rules["request"] <= {f"{a}/{n}" for a in rules["actions"]
                                    for n in ACTION_SERVICES}
    with pytest.raises(AssertionError):        # the checker does reject a wrong structure
        check_structure(ET.fromstring('<policy version="0.2.0"><enclaves><enclave path="/a">'
                                      '<profiles><profile ns="/" node="a"><topics '
                                      'publish="MAYBE"><topic>/x</topic></topics></profile>'
                                      '</profiles></enclave></enclaves></policy>'))


def used_by(probe, node):
    """(published, subscribed, served, called) names of `node` as the ROS graph reports."""
    name, ns = node.get_name(), node.get_namespace()
    return tuple({t for t, _ in f(name, ns)} for f in (
        probe.get_publisher_names_and_types_by_node,
        probe.get_subscriber_names_and_types_by_node,
        probe.get_service_names_and_types_by_node,
        probe.get_client_names_and_types_by_node))


def settled_graph(probe, nodes, timeout=20.0):
    """Each node's graph entries once two reads a little apart agree."""
    deadline = time.monotonic() + timeout
    last = None
    while time.monotonic() < deadline:
        now = {n.get_name(): used_by(probe, n) for n in nodes}
        if now == last and all(u[0] for u in now.values()):
            return now
        last = now
        time.sleep(0.3)
    raise AssertionError(f"the ROS graph did not settle: {last}")


def test_every_topic_and_service_the_real_nodes_use_is_allowed(tmp_path):
    from orthocal_ros.nodes.bag_replay import BagReplayNode
    from orthocal_ros.nodes.bringup import _factories

    policy = load_policy()
    sample = Path(__file__).resolve().parent.parent / "bags" / "sample"
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    made = {}
    seen = {}
    try:
        factories = _factories()
        for name in ENCLAVES[:-1]:
            kw = {"context": ctx}
            if name == "camera_sim":        # vision mode first (cheap: in process, 1 Hz)
                kw["parameter_overrides"] = [Parameter("mode", value="vision"),
                                             Parameter("vision_worker", value=False),
                                             Parameter("vision_rate_hz", value=1.0)]
            if name == "calibrator":        # with the action client (and /rosout read)
                kw["parameter_overrides"] = [Parameter("command_interface", value="action")]
            made[name] = factories[name](**kw)
        made["bag_replay"] = BagReplayNode(sample, context=ctx)
        probe = made["planner"]
        for mode in ("vision", "model"):
            if mode == "model":
                result = made["camera_sim"].set_parameters([Parameter("mode", value="model")])
                assert result[0].successful, result[0].reason
            graph = settled_graph(probe, list(made.values()))
            for name, used in graph.items():
                seen.setdefault(name, [set(), set(), set(), set()])
                for acc, got in zip(seen[name], used):
                    acc |= got
        namespaces = {name: node.get_namespace() for name, node in made.items()}
        assert "/orthocal/image_raw" in seen["camera_sim"][0]           # both modes seen
        assert "/orthocal/board_pose" in seen["camera_sim"][0]
    finally:
        for node in made.values():
            close = getattr(node, "close", None)
            if close:
                close()
            node.destroy_node()
        ctx.try_shutdown()
    for name, (pub, sub, srv, cli) in seen.items():
        ns, node, rules = policy[f"{NS}/{name}"]
        assert node == name and ns == namespaces[name]
        assert pub <= rules["publish"], (name, pub - rules["publish"])
        assert sub <= rules["subscribe"], (name, sub - rules["subscribe"])
        assert srv <= rules["reply"], (name, srv - rules["reply"])
        assert cli <= rules["request"], (name, cli - rules["request"])
        # and nothing more than the node uses (beyond what every node may use)
        extra_sub = {f"{NS}/image_recorded"} if name == "calibrator" else set()  # bringup remap
        if name == "bag_replay":            # a run bag's topics: more than the sample holds
            from orthocal_ros.nodes.calibrator import CAMERA_RECORDED, RECORDED, TRAJECTORY_TOPIC
            named = {"trajectory": TRAJECTORY_TOPIC}              # a parameter's default
            assert rules["publish"] - COMMON_PUB == {"/tf_static"} | {
                f"{NS}/{named.get(t, t)}"
                for t in RECORDED + CAMERA_RECORDED + ("image_recorded",)}
        else:
            assert rules["publish"] - COMMON_PUB == pub - COMMON_PUB, name
        assert rules["subscribe"] - COMMON_SUB == (sub | extra_sub) - COMMON_SUB, name
        assert rules["reply"] == srv, name
