//! The driver conformance suite, run against the simulated arm in each scene.

use advice_drivers::{PegInHole, PickPlace, Scene, SimArm, SimConfig};

mod empty {
    use super::*;
    advice_drivers::conformance_tests!(SimArm::panda(SimConfig::default(), Scene::Empty).unwrap());
}

mod peg_scene {
    use super::*;
    advice_drivers::conformance_tests!(
        SimArm::panda(SimConfig::default(), Scene::PegInHole(PegInHole::default())).unwrap()
    );
}

mod pick_scene {
    use super::*;
    advice_drivers::conformance_tests!(
        SimArm::panda(SimConfig::default(), Scene::PickPlace(PickPlace::default())).unwrap()
    );
}
