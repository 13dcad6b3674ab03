"""franka-sim (a MuJoCo FR3 robot server, an independent FCI implementation) on a given
loopback address, for advice's FciArm to drive.

Usage: franka_sim_server.py URDF HOST VERSION. The arm of URDF (the fingers dropped) is
compiled to MJCF for MuJoCo and passed through $FR3_MJCF, so nothing is downloaded. Prints
"listening" once the server runs.
"""
import os
import re
import sys
import tempfile

import mujoco


def arm_mjcf(urdf_path):
    src = open(urdf_path).read()
    src = re.sub(r'<link name="[a-z_]*finger">.*?</link>', "", src, flags=re.S)
    src = re.sub(r'<joint name="[a-z_]*finger_joint\d"[^>]*>.*?</joint>', "", src, flags=re.S)
    out = tempfile.mkdtemp(prefix="advice-franka-sim-")
    urdf = os.path.join(out, "arm.urdf")
    open(urdf, "w").write(src)
    model = mujoco.MjModel.from_xml_path(urdf)
    mjcf = os.path.join(out, "arm.xml")
    mujoco.mj_saveLastXML(mjcf, model)
    # The joints' damping and rotor armature, as the FR3 model franka-sim is tuned for has
    # them (MuJoCo Menagerie franka_fr3_v2: armature 0.1); a URDF carries neither.
    text = open(mjcf).read()
    text = re.sub(r'(<joint name="[a-z_]*joint\d")', r'\1 damping="DAMPING" armature="ARMATURE"', text)
    text = text.replace("DAMPING", os.environ.get("ADVICE_FS_DAMPING", "1")).replace(
        "ARMATURE", os.environ.get("ADVICE_FS_ARMATURE", "0.1"))
    # The base and link 1 collision meshes touch, and the contact's dry friction holds joint 1
    # (franka-sim's own notes call such a contact a brake the real arm does not have; Menagerie
    # excludes the pair). ADVICE_FS_EXCLUDE_BASE_CONTACT=1 excludes it too: joint 1 then moves,
    # but franka-sim's velocity-only servo drifts in the null space of joints 1 and 3 (see
    # docs/fci.md), so the conformance tests run with the contact, as franka-sim builds it.
    if os.environ.get("ADVICE_FS_EXCLUDE_BASE_CONTACT") == "1":
        text = text.replace(
            "</mujoco>",
            '  <contact>\n    <exclude body1="world" body2="panda_link1"/>\n  </contact>\n</mujoco>',
        )
    open(mjcf, "w").write(text)
    return mjcf


def main(urdf, host, version):
    os.environ["FR3_MJCF"] = arm_mjcf(urdf)
    from franka_sim.franka_sim_server import FrankaSimServer

    server = FrankaSimServer(host=host, protocol_version=int(version), enable_gripper=True)
    print("listening", flush=True)
    server.start()


if __name__ == "__main__":
    main(*sys.argv[1:4])
