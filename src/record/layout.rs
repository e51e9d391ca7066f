//! The viewer layouts, one per purpose, as a plain tree of containers and views that tests
//! can inspect ([`Layout`]); `blueprint.rs` turns a tree into Rerun's blueprint.
//!
//! - [`Layout::session`] (`run`, `compare` and the experiments that record controller runs):
//!   pages of at most [`IMAGE_PLANES_PER_PAGE`] image planes, each page with a 3D view of its
//!   own runs only; shared plots; "what went wrong", the events, the results table and the
//!   numbers of Ĵ, J and Ĵ − J.
//! - [`Layout::jacobian`] (`experiment jacobian-rmsd --save`): one image plane (every
//!   estimator sees the same motion), ‖Ĵ − J‖_F of every estimator in one large panel, the
//!   estimators' internals, and each estimator's Ĵ, J and Ĵ − J as numbers.
//! - [`Layout::koopman`] (`experiment koopman-rmsd --save`): one panel per state, the truth
//!   against each model's prediction, and the results table.

use super::paths::{leaf, run_root};
use super::signals::{PanelLegend, PlotTab, Shows, ESTIMATOR_INTERNALS, PANELS};

/// Image planes on one page of a session layout; more runs get more pages (tabs).
pub const IMAGE_PLANES_PER_PAGE: usize = 4;

/// Margin around the image border in an image-plane view, as a fraction of the image size.
const IMAGE_MARGIN: f64 = 0.04;

/// Entity of the experiment's result table (a text document).
pub const RESULTS_ENTITY: &str = "/results";

/// What a view shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ViewKind {
    /// A run's image plane (2D).
    ImagePlane,
    /// The world in 3D: target, obstacles and the arms and cameras of chosen runs.
    World3D,
    /// Scalars over time.
    TimeSeries,
    /// Leveled text entries on the timeline (click one to go there).
    TextLog,
    /// A text document (markdown) at the current time.
    TextDocument,
}

/// Where a time-series legend goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LegendCorner {
    /// Top left (estimation errors start from the prior's, usually below the peaks the
    /// motion brings later).
    TopLeft,
    /// Top right (the image errors fall away from it).
    TopRight,
    /// Bottom right.
    BottomRight,
}

/// One view of a layout.
#[derive(Debug, Clone, PartialEq)]
pub struct ViewSpec {
    /// What it shows.
    pub kind: ViewKind,
    /// Title shown on its tab.
    pub title: String,
    /// Space origin (entity path).
    pub origin: String,
    /// Entity queries, each `+ <absolute path>` (may end in `/**`).
    pub contents: Vec<String>,
    /// Time series: where the legend goes; `None` hides it. Legends sit over the curves, so
    /// a layout shows one key of the run colours in its main panel and hides the others
    /// (hovering a curve names it), except where one run's components need telling apart.
    pub legend: Option<LegendCorner>,
    /// Image planes: the region shown, pixels `[x_min, y_min, x_max, y_max]` (the whole image
    /// with a margin, so every run is framed at the same scale).
    pub bounds_px: Option<[f64; 4]>,
}

impl ViewSpec {
    fn new(kind: ViewKind, title: impl Into<String>, origin: impl Into<String>) -> Self {
        Self {
            kind,
            title: title.into(),
            origin: origin.into(),
            contents: Vec::new(),
            legend: None,
            bounds_px: None,
        }
    }

    fn with_contents(mut self, contents: Vec<String>) -> Self {
        self.contents = contents;
        self
    }

    fn with_legend(mut self, legend: Option<LegendCorner>) -> Self {
        self.legend = legend;
        self
    }

    /// Whether the query `+ <path>` (exactly, or as `<path>/**`) is among the contents.
    pub fn shows(&self, path: &str) -> bool {
        self.contents
            .iter()
            .any(|c| c == &format!("+ {path}") || c == &format!("+ {path}/**"))
    }
}

/// How a container arranges its children.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ContainerKind {
    /// Side by side.
    Horizontal,
    /// One above the other.
    Vertical,
    /// In a grid.
    Grid,
    /// One at a time, in tabs.
    Tabs,
}

/// A node of a layout: a view, or a container of nodes.
#[derive(Debug, Clone, PartialEq)]
pub enum Node {
    /// A view.
    View(ViewSpec),
    /// A container.
    Container {
        /// How the children are arranged.
        kind: ContainerKind,
        /// Name (the tab title when the container is itself in tabs).
        name: Option<String>,
        /// Relative sizes of the children (horizontal: columns, vertical: rows); empty means
        /// equal.
        shares: Vec<f32>,
        /// The children.
        children: Vec<Node>,
    },
}

impl Node {
    fn container(kind: ContainerKind, children: Vec<Node>) -> Self {
        Node::Container {
            kind,
            name: None,
            shares: Vec::new(),
            children,
        }
    }

    fn named(mut self, new_name: &str) -> Self {
        if let Node::Container { name, .. } = &mut self {
            *name = Some(new_name.to_string());
        }
        self
    }

    fn shared(mut self, new_shares: &[f32]) -> Self {
        if let Node::Container { shares, .. } = &mut self {
            *shares = new_shares.to_vec();
        }
        self
    }

    fn horizontal(children: Vec<Node>) -> Self {
        Self::container(ContainerKind::Horizontal, children)
    }

    fn vertical(children: Vec<Node>) -> Self {
        Self::container(ContainerKind::Vertical, children)
    }

    fn grid(children: Vec<Node>) -> Self {
        Self::container(ContainerKind::Grid, children)
    }

    fn tabs(children: Vec<Node>) -> Self {
        Self::container(ContainerKind::Tabs, children)
    }

    /// Tabs when there are several children, the child itself when there is one.
    fn tabs_or_single(mut children: Vec<Node>) -> Self {
        if children.len() == 1 {
            children.remove(0)
        } else {
            Self::tabs(children)
        }
    }

    fn visit<'a>(&'a self, f: &mut dyn FnMut(&'a Node)) {
        f(self);
        if let Node::Container { children, .. } = self {
            for c in children {
                c.visit(f);
            }
        }
    }
}

/// What a layout is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Purpose {
    /// Controller runs side by side (`run`, `compare`, the recorded experiments).
    Session,
    /// Stepping through Jacobian estimates (`experiment jacobian-rmsd`).
    Jacobian,
    /// Koopman models' predictions against the truth (`experiment koopman-rmsd`).
    Koopman,
    /// A run as given beside its variants with one belief replaced by the truth
    /// (`diagnose`).
    Diagnose,
}

/// A run as a layout needs it: its name and image size.
#[derive(Debug, Clone, PartialEq)]
pub struct RunPanel {
    /// Run name (`/runs/<name>`).
    pub name: String,
    /// Image width and height, pixels.
    pub image_size_px: (u32, u32),
    /// The run's camera is rendered (the layout then shows the detector's panels).
    pub rendered: bool,
}

/// A viewer layout: a tree of containers and views.
#[derive(Debug, Clone, PartialEq)]
pub struct Layout {
    /// What it is for.
    pub purpose: Purpose,
    /// The runs shown, in colour order (run `i` has colour `i` in every panel).
    pub runs: Vec<String>,
    /// The root container.
    pub root: Node,
}

impl Layout {
    /// Every view, depth first.
    pub fn views(&self) -> Vec<&ViewSpec> {
        let mut out = Vec::new();
        self.root.visit(&mut |n| {
            if let Node::View(v) = n {
                out.push(v);
            }
        });
        out
    }

    /// The views of one kind.
    pub fn views_of(&self, kind: ViewKind) -> Vec<&ViewSpec> {
        self.views()
            .into_iter()
            .filter(|v| v.kind == kind)
            .collect()
    }

    /// The view titled `title`, if any.
    pub fn view(&self, title: &str) -> Option<&ViewSpec> {
        self.views().into_iter().find(|v| v.title == title)
    }

    /// Every container as (kind, name, number of children), depth first.
    pub fn containers(&self) -> Vec<(ContainerKind, Option<&str>, usize)> {
        let mut out = Vec::new();
        self.root.visit(&mut |n| {
            if let Node::Container {
                kind,
                name,
                children,
                ..
            } = n
            {
                out.push((*kind, name.as_deref(), children.len()));
            }
        });
        out
    }

    /// The layout of controller runs side by side. With more than
    /// [`IMAGE_PLANES_PER_PAGE`] runs the image planes and the 3D view come in pages (tabs),
    /// each 3D view showing only the arms and cameras of its page.
    pub fn session(runs: &[RunPanel]) -> Layout {
        let roots = run_roots(runs);
        let pages = session_pages(runs, &roots);
        // With one run, the small panels keep their legends so that its components can be
        // told apart.
        let components_legend = (runs.len() == 1).then_some(LegendCorner::TopRight);
        let plots = session_plots(&roots, components_legend);
        let rendered = runs.iter().any(|r| r.rendered);
        let more = session_more_plots(&roots, components_legend, rendered);
        let bottom = Node::horizontal(vec![
            Node::tabs(vec![plots, more]),
            session_side(runs, &roots),
        ])
        .shared(&[2.6, 1.4]);
        Layout {
            purpose: Purpose::Session,
            runs: runs.iter().map(|r| r.name.clone()).collect(),
            root: Node::vertical(vec![Node::tabs_or_single(pages), bottom]).shared(&[1.1, 1.0]),
        }
    }

    /// The layout of a diagnosis: the session's image planes (the run as given first, then
    /// its variants), and below them a large panel of the Jacobian error beside the
    /// session's plots and side panels. The large panel shows ‖Ĵ − J‖_F of the Jacobian each
    /// run used, and for the `+true_jacobian` variants the error of the estimate they ran but
    /// did not use (`controller/estimate_error_fro`).
    pub fn diagnose(runs: &[RunPanel]) -> Layout {
        let roots = run_roots(runs);
        let pages = session_pages(runs, &roots);
        let components_legend = (runs.len() == 1).then_some(LegendCorner::TopRight);
        let rendered = runs.iter().any(|r| r.rendered);
        let jacobian = series(
            "‖Ĵ − J‖_F of the Jacobian used, and of the unused estimate (+true_jacobian)",
            &roots,
            &[
                one(leaf::JACOBIAN_ERROR_FRO),
                format!("{}/estimate_error_fro", leaf::CONTROLLER),
            ],
            // The errors fall from the prior's peak to a plateau: the top right is free.
            Some(LegendCorner::TopRight),
        );
        let bottom = Node::horizontal(vec![
            jacobian,
            Node::tabs(vec![
                session_plots(&roots, components_legend),
                session_more_plots(&roots, components_legend, rendered),
            ]),
            session_side(runs, &roots),
        ])
        .shared(&[1.6, 1.8, 1.1]);
        Layout {
            purpose: Purpose::Diagnose,
            runs: runs.iter().map(|r| r.name.clone()).collect(),
            root: Node::vertical(vec![Node::tabs_or_single(pages), bottom]).shared(&[1.1, 1.0]),
        }
    }

    /// The layout for stepping through Jacobian estimates: the estimators of `runs` see the
    /// same motion, so one image plane (the first run's); ‖Ĵ − J‖_F of every estimator in one
    /// large panel; their internals; each estimator's Ĵ, J and Ĵ − J as numbers.
    pub fn jacobian(runs: &[RunPanel]) -> Layout {
        let roots = run_roots(runs);
        let image = runs.first().zip(roots.first()).map(|(run, root)| {
            Node::View(image_plane(
                run,
                root,
                "image plane (every estimator sees this motion)",
            ))
        });
        let error = series(
            "‖Ĵ − J‖_F of every estimator",
            &roots,
            &[one(leaf::JACOBIAN_ERROR_FRO)],
            Some(LegendCorner::TopLeft),
        );
        let top = Node::horizontal(image.into_iter().chain([error]).collect()).shared(&[1.0, 2.2]);
        let mut internals: Vec<Node> = ESTIMATOR_INTERNALS
            .iter()
            .map(|(name, title)| {
                let internal = format!("{}/{name}", leaf::JACOBIAN);
                series(title, &roots, &[internal], None)
            })
            .collect();
        internals.push(series(
            "running RMSD of ‖Ĵ − J‖_F",
            &roots,
            &[one(leaf::JACOBIAN_RMSD)],
            None,
        ));
        let numbers = Node::tabs(jacobian_numbers(runs, &roots));
        let logs = Node::tabs(vec![
            Node::View(text_log("events", &roots, leaf::EVENTS)),
            Node::View(results()),
        ]);
        let bottom = Node::horizontal(vec![
            Node::grid(internals).named("estimator internals"),
            Node::vertical(vec![numbers, logs]).shared(&[2.0, 1.0]),
        ])
        .shared(&[2.0, 1.5]);
        Layout {
            purpose: Purpose::Jacobian,
            runs: runs.iter().map(|r| r.name.clone()).collect(),
            root: Node::vertical(vec![top, bottom]).shared(&[1.0, 1.3]),
        }
    }

    /// The layout of Koopman predictions: one panel per state with the truth (entity
    /// `/koopman/<state>/truth`) and each model's prediction (`/koopman/<state>/<model>`),
    /// and the results table.
    pub fn koopman(states: &[String], models: &[String]) -> Layout {
        let panels: Vec<Node> = states
            .iter()
            .enumerate()
            .map(|(i, state)| {
                let base = format!("/koopman/{state}");
                let contents = std::iter::once("truth")
                    .chain(models.iter().map(String::as_str))
                    .map(|leaf| format!("+ {base}/{leaf}"))
                    .collect();
                Node::View(
                    ViewSpec::new(
                        ViewKind::TimeSeries,
                        format!("{state}: truth and predictions"),
                        "/koopman",
                    )
                    .with_contents(contents)
                    // The key of the model colours, once.
                    .with_legend((i == 0).then_some(LegendCorner::TopRight)),
                )
            })
            .collect();
        Layout {
            purpose: Purpose::Koopman,
            runs: Vec::new(),
            root: Node::vertical(vec![
                Node::grid(panels).named("states"),
                Node::View(results()),
            ])
            .shared(&[3.0, 1.0]),
        }
    }
}

/// The session's pages: per page of at most [`IMAGE_PLANES_PER_PAGE`] runs, their image
/// planes and a 3D view of their arms and cameras.
fn session_pages(runs: &[RunPanel], roots: &[String]) -> Vec<Node> {
    runs.chunks(IMAGE_PLANES_PER_PAGE)
        .zip(roots.chunks(IMAGE_PLANES_PER_PAGE))
        .enumerate()
        .map(|(p, (page, page_roots))| {
            let first = p * IMAGE_PLANES_PER_PAGE + 1;
            let title = if runs.len() <= IMAGE_PLANES_PER_PAGE {
                "runs".to_string()
            } else {
                format!("runs {first}–{}", first + page.len() - 1)
            };
            let images: Vec<Node> = page
                .iter()
                .zip(page_roots)
                .map(|(run, root)| Node::View(image_plane(run, root, &run.name)))
                .collect();
            let image_share = if page.len() == 1 { 1.0 } else { 2.0 };
            Node::horizontal(vec![
                Node::grid(images).named("image planes"),
                Node::View(world(&format!("world: {title}"), page_roots)),
            ])
            .named(&title)
            .shared(&[image_share, 1.0])
        })
        .collect()
}

/// The session's main plots: ‖e‖, τ, q and the Jacobian error ([`PANELS`]).
fn session_plots(roots: &[String], components_legend: Option<LegendCorner>) -> Node {
    Node::grid(panels(PlotTab::Main, roots, components_legend, false)).named("plots")
}

/// The session's second tab of plots ([`PANELS`]: q̇, per-point error, visibility, twist,
/// internals, solver and step time) and the solver's status.
/// The detector's panels only when a run has the rendered camera.
fn session_more_plots(
    roots: &[String],
    components_legend: Option<LegendCorner>,
    rendered: bool,
) -> Node {
    let mut views = panels(PlotTab::More, roots, components_legend, rendered);
    views.push(Node::View(text_log(
        "solver status",
        roots,
        leaf::SOLVER_STATUS,
    )));
    Node::grid(views).named("more plots")
}

/// The time-series panels of one tab, in [`PANELS`] order (the rendered camera's only with
/// `rendered`).
fn panels(
    tab: PlotTab,
    roots: &[String],
    components_legend: Option<LegendCorner>,
    rendered: bool,
) -> Vec<Node> {
    PANELS
        .iter()
        .filter(|p| p.tab == tab && (rendered || !p.rendered_only))
        .map(|p| {
            let legend = match p.legend {
                PanelLegend::RunColours => Some(LegendCorner::TopRight),
                PanelLegend::Components => components_legend,
            };
            let shows: Vec<String> = p
                .shows
                .iter()
                .flat_map(|q| match *q {
                    Shows::Leaf(leaf) => vec![one(leaf)],
                    Shows::Below(leaf) => vec![all(leaf)],
                    Shows::Children(leaf, names) => names
                        .iter()
                        .map(|(name, _)| format!("{leaf}/{name}"))
                        .collect(),
                })
                .collect();
            series(p.title, roots, &shows, legend)
        })
        .collect()
}

/// The session's side panel: "what went wrong", then the events, the results and each run's
/// Jacobian numbers as tabs.
fn session_side(runs: &[RunPanel], roots: &[String]) -> Node {
    let mut side_tabs = vec![
        Node::View(text_log("events", roots, leaf::EVENTS)),
        Node::View(results()),
    ];
    side_tabs.extend(jacobian_numbers(runs, roots));
    Node::vertical(vec![
        Node::View(text_log("what went wrong", roots, leaf::MOMENTS)),
        Node::tabs(side_tabs),
    ])
    .shared(&[1.0, 1.4])
}

/// The entity `leaf` of each run.
fn one(leaf: &str) -> String {
    leaf.to_string()
}

/// Everything below `leaf` in each run.
fn all(leaf: &str) -> String {
    format!("{leaf}/**")
}

fn run_roots(runs: &[RunPanel]) -> Vec<String> {
    runs.iter().map(|r| run_root(&r.name).to_string()).collect()
}

fn image_plane(run: &RunPanel, root: &str, title: &str) -> ViewSpec {
    let (w, h) = (
        f64::from(run.image_size_px.0),
        f64::from(run.image_size_px.1),
    );
    let m = IMAGE_MARGIN * w.max(h);
    let image = format!("{root}/{}", leaf::IMAGE);
    let mut v = ViewSpec::new(ViewKind::ImagePlane, title, image.clone())
        .with_contents(vec![format!("+ {image}/**")]);
    v.bounds_px = Some([-m, -m, w + m, h + m]);
    v
}

fn world(title: &str, roots: &[String]) -> ViewSpec {
    let mut contents = vec!["+ /world/**".to_string()];
    for root in roots {
        contents.push(format!("+ {root}/{}/**", leaf::ARM));
        contents.push(format!("+ {root}/{}", leaf::CAMERA));
        contents.push(format!("+ {root}/{}", leaf::FRUSTUM));
    }
    ViewSpec::new(ViewKind::World3D, title, "/").with_contents(contents)
}

/// A time series with the leaves `suffixes` (relative to `/runs/<run>`) of every run.
fn series(
    title: &str,
    roots: &[String],
    suffixes: &[String],
    legend: Option<LegendCorner>,
) -> Node {
    let contents = roots
        .iter()
        .flat_map(|root| suffixes.iter().map(move |s| format!("+ {root}/{s}")))
        .collect();
    Node::View(
        ViewSpec::new(ViewKind::TimeSeries, title, "/runs")
            .with_contents(contents)
            .with_legend(legend),
    )
}

fn text_log(title: &str, roots: &[String], leaf: &str) -> ViewSpec {
    ViewSpec::new(ViewKind::TextLog, title, "/runs")
        .with_contents(roots.iter().map(|r| format!("+ {r}/{leaf}")).collect())
}

fn results() -> ViewSpec {
    ViewSpec::new(ViewKind::TextDocument, "results", RESULTS_ENTITY)
        .with_contents(vec![format!("+ {RESULTS_ENTITY}")])
}

/// One text document per run with the numbers of Ĵ, J and Ĵ − J.
fn jacobian_numbers(runs: &[RunPanel], roots: &[String]) -> Vec<Node> {
    runs.iter()
        .zip(roots)
        .map(|(run, root)| {
            let path = format!("{root}/{}", leaf::JACOBIAN_NUMBERS);
            Node::View(
                ViewSpec::new(
                    ViewKind::TextDocument,
                    format!("{}: Ĵ, J, Ĵ − J", run.name),
                    path.clone(),
                )
                .with_contents(vec![format!("+ {path}")]),
            )
        })
        .collect()
}
