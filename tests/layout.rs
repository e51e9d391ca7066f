//! The viewer layouts' structure: which views, showing which entities (the screenshots in
//! the README show what they look like).

use servoscope::record::{
    ContainerKind, Layout, Purpose, RunPanel, ViewKind, IMAGE_PLANES_PER_PAGE, RESULTS_ENTITY,
};

fn panels(names: &[&str]) -> Vec<RunPanel> {
    names
        .iter()
        .map(|n| RunPanel {
            name: n.to_string(),
            image_size_px: (640, 480),
            rendered: false,
        })
        .collect()
}

fn twelve() -> Vec<String> {
    (0..12).map(|i| format!("run{i}")).collect()
}

#[test]
fn twelve_runs_come_in_pages_of_four_with_their_own_3d_view() {
    let names = twelve();
    let refs: Vec<&str> = names.iter().map(String::as_str).collect();
    let layout = Layout::session(&panels(&refs));
    assert_eq!(layout.purpose, Purpose::Session);
    assert_eq!(layout.runs, names);

    let images = layout.views_of(ViewKind::ImagePlane);
    assert_eq!(images.len(), 12);
    for (v, name) in images.iter().zip(&names) {
        assert_eq!(v.origin, format!("/runs/{name}/image"));
        // Framed on the whole image, the same for every run.
        let [x0, y0, x1, y1] = v.bounds_px.expect("image bounds");
        assert!(
            x0 < 0.0 && y0 < 0.0 && x1 > 640.0 && y1 > 480.0,
            "{:?}",
            v.bounds_px
        );
        assert!(x1 - x0 < 1.2 * 640.0);
        assert_eq!(v.bounds_px, images[0].bounds_px);
    }
    // Three pages (tabs), each with at most four image planes and a 3D view of its runs.
    let pages: Vec<_> = layout
        .containers()
        .into_iter()
        .filter(|(_, name, _)| name.is_some_and(|n| n.starts_with("runs ")))
        .collect();
    assert_eq!(pages.len(), 3, "{:#?}", layout.containers());
    assert!(layout
        .containers()
        .iter()
        .any(|(kind, _, n)| *kind == ContainerKind::Tabs && *n == 3));
    let worlds = layout.views_of(ViewKind::World3D);
    assert_eq!(worlds.len(), 3);
    for (page, world) in worlds.iter().enumerate() {
        assert!(world.shows("/world"));
        for (i, name) in names.iter().enumerate() {
            let on_page = i / IMAGE_PLANES_PER_PAGE == page;
            assert_eq!(
                world.shows(&format!("/runs/{name}/arm")),
                on_page,
                "page {page}, {name}"
            );
            assert_eq!(world.shows(&format!("/runs/{name}/camera")), on_page);
        }
    }

    // Shared plots: every run in each; only the ‖e‖ panel keeps its legend.
    let error = layout.view("‖e‖ (px)").expect("error panel");
    assert!(error.legend.is_some());
    let torques = layout.view("joint torques τ (N·m)").expect("torque panel");
    let keyed = layout
        .views_of(ViewKind::TimeSeries)
        .iter()
        .filter(|v| v.legend.is_some())
        .count();
    assert_eq!(keyed, 1, "one key of the run colours");
    for name in &names {
        assert!(error.shows(&format!("/runs/{name}/error/norm_px")));
        assert!(torques.shows(&format!("/runs/{name}/joints/tau")));
    }
    // What went wrong, events, results, the numbers of Ĵ.
    let moments = layout.view("what went wrong").expect("moments");
    assert_eq!(moments.kind, ViewKind::TextLog);
    let events = layout.view("events").expect("events");
    for name in &names {
        assert!(moments.shows(&format!("/runs/{name}/moments")));
        assert!(events.shows(&format!("/runs/{name}/events")));
        let numbers = layout
            .view(&format!("{name}: Ĵ, J, Ĵ − J"))
            .expect("numbers");
        assert_eq!(numbers.kind, ViewKind::TextDocument);
        assert!(numbers.shows(&format!("/runs/{name}/jacobian/numbers")));
    }
    assert!(layout.view("results").unwrap().shows(RESULTS_ENTITY));
    // No colour maps of tensors any more.
    let kinds: Vec<ViewKind> = layout.views().iter().map(|v| v.kind).collect();
    assert!(kinds.iter().all(|k| matches!(
        k,
        ViewKind::ImagePlane
            | ViewKind::World3D
            | ViewKind::TimeSeries
            | ViewKind::TextLog
            | ViewKind::TextDocument
    )));
}

#[test]
fn one_run_has_one_page_and_legends_for_its_components() {
    let layout = Layout::session(&panels(&["ibvs"]));
    assert_eq!(layout.views_of(ViewKind::ImagePlane).len(), 1);
    assert_eq!(layout.views_of(ViewKind::World3D).len(), 1);
    assert!(layout
        .containers()
        .iter()
        .all(|(_, name, _)| !name.is_some_and(|n| n.starts_with("runs "))));
    assert!(layout
        .view("joint torques τ (N·m)")
        .unwrap()
        .legend
        .is_some());
    // Every view title is unique (the tests and the user find views by title).
    let mut titles: Vec<&str> = layout.views().iter().map(|v| v.title.as_str()).collect();
    let n = titles.len();
    titles.sort_unstable();
    titles.dedup();
    assert_eq!(titles.len(), n);
}

#[test]
fn the_detectors_panels_appear_only_with_a_rendered_run() {
    let title = "detection error (px, rendered camera)";
    let points = Layout::session(&panels(&["ibvs", "kin_mpc"]));
    assert!(points.view(title).is_none());
    let mut mixed = panels(&["ibvs", "kin_mpc"]);
    mixed[1].rendered = true;
    let layout = Layout::session(&mixed);
    let view = layout.view(title).expect("the detector's error panel");
    assert!(view.shows("/runs/kin_mpc/detection/error_px"), "{view:?}");
    assert!(layout
        .views()
        .iter()
        .any(|v| v.title.starts_with("detector status")));
}

#[test]
fn the_jacobian_layout_has_one_image_plane_and_every_estimator_in_one_panel() {
    let names = ["analytic", "kf", "arkf", "broyden"];
    let layout = Layout::jacobian(&panels(&names));
    assert_eq!(layout.purpose, Purpose::Jacobian);
    let images = layout.views_of(ViewKind::ImagePlane);
    assert_eq!(images.len(), 1);
    assert_eq!(images[0].origin, "/runs/analytic/image");
    let error = layout
        .view("‖Ĵ − J‖_F of every estimator")
        .expect("the large error panel");
    for n in names {
        assert!(error.shows(&format!("/runs/{n}/jacobian/error_fro")));
    }
    for (title, leaf) in [
        ("adaptive factor α(k)", "alpha"),
        ("innovation ‖ε‖ (px)", "innovation_norm_px"),
        ("covariance trace tr P", "covariance_trace"),
        ("gated updates (1 = skipped)", "gated"),
    ] {
        let v = layout.view(title).unwrap_or_else(|| panic!("no {title}"));
        for n in names {
            assert!(v.shows(&format!("/runs/{n}/jacobian/{leaf}")), "{title}");
        }
    }
    for n in names {
        let numbers = layout.view(&format!("{n}: Ĵ, J, Ĵ − J")).expect("numbers");
        assert!(numbers.shows(&format!("/runs/{n}/jacobian/numbers")));
    }
    // One key of the estimator colours, in the large panel; none over the small ones.
    let keyed: Vec<&str> = layout
        .views_of(ViewKind::TimeSeries)
        .iter()
        .filter(|v| v.legend.is_some())
        .map(|v| v.title.as_str())
        .collect();
    assert_eq!(keyed, ["‖Ĵ − J‖_F of every estimator"]);
    // What means nothing here is not shown: the controller's step time, the arm in 3D.
    assert!(layout.view("controller step time (µs)").is_none());
    assert!(layout.views_of(ViewKind::World3D).is_empty());
    assert!(layout.view("results").unwrap().shows(RESULTS_ENTITY));
}

#[test]
fn the_koopman_layout_has_one_panel_per_state() {
    let states: Vec<String> = ["q0", "q1", "qd0", "qd1"].map(String::from).to_vec();
    let models: Vec<String> = ["dmdc", "nlift_10"].map(String::from).to_vec();
    let layout = Layout::koopman(&states, &models);
    assert_eq!(layout.purpose, Purpose::Koopman);
    let series = layout.views_of(ViewKind::TimeSeries);
    assert_eq!(series.len(), 4);
    for (v, s) in series.iter().zip(&states) {
        assert!(v.shows(&format!("/koopman/{s}/truth")));
        for m in &models {
            assert!(v.shows(&format!("/koopman/{s}/{m}")));
        }
    }
    // One key of the model colours; legends elsewhere would sit over the curves.
    let legends: Vec<bool> = series.iter().map(|v| v.legend.is_some()).collect();
    assert_eq!(legends, [true, false, false, false]);
    assert!(layout.view("results").unwrap().shows(RESULTS_ENTITY));
}
