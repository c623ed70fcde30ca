"""The new-session dialog: engine, module, plan points and the inspector's statements."""

from PySide6.QtWidgets import (
    QAbstractItemView,
    QComboBox,
    QDialog,
    QDialogButtonBox,
    QFormLayout,
    QHBoxLayout,
    QHeaderView,
    QLabel,
    QLineEdit,
    QPushButton,
    QTableWidget,
    QVBoxLayout,
    QWidget,
)

from ppcm_gui.inspection import (
    LOCATIONS,
    MODULES,
    InspectionError,
    PlanPoint,
    Session,
    SessionInfo,
    SessionStore,
)
from ppcm_gui.widgets.theme import DANGER

FREE = -1  # "no plan point": captures are named from the session defaults


def parse_percent(text: str) -> float | None:
    text = text.strip().rstrip("%").strip()
    if not text:
        return None
    try:
        return float(text)
    except ValueError:
        raise InspectionError(
            f"percent inspected = {text!r}: expected a number [0, 100] or empty (not stated)"
        ) from None


def parse_blade(text: str, where: str) -> int | None:
    text = text.strip()
    if not text:
        return None
    try:
        return int(text)
    except ValueError:
        raise InspectionError(
            f"{where} blade = {text!r}: expected a whole number [0, 9999] or empty"
        ) from None


# ----------------------------------------------------------------- new session


class SessionDialog(QDialog):
    """ESN, module, default stage/blade/location, operator and the plan of points to visit."""

    PLAN_COLUMNS = ("Stage", "Blade", "Location", "Note")

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.setWindowTitle("New inspection session")
        self.esn = QLineEdit()
        self.esn.setPlaceholderText("engine serial number")
        self.module = QComboBox()
        self.module.setEditable(True)
        self.module.addItems(MODULES)
        self.module.setCurrentText("HPC")
        self.stage = QLineEdit()
        self.blade = QLineEdit()
        self.blade.setPlaceholderText("empty: not a single blade")
        self.location = QComboBox()
        self.location.addItems(LOCATIONS)
        self.operator = QLineEdit()
        self.engine_model = QLineEdit()
        self.engine_model.setPlaceholderText("e.g. V2500-A5")
        self.work_order = QLineEdit()
        self.scope = QLineEdit()
        self.scope.setPlaceholderText("what the task card asks to inspect")
        self.percent = QLineEdit()
        self.percent.setPlaceholderText("percent of the component inspected (empty: not stated)")
        form = QFormLayout()
        form.addRow("Engine model", self.engine_model)
        form.addRow("Engine serial (ESN)", self.esn)
        form.addRow("Module", self.module)
        form.addRow("Stage", self.stage)
        form.addRow("Blade", self.blade)
        form.addRow("Location", self.location)
        form.addRow("Operator", self.operator)
        form.addRow("Work order", self.work_order)
        form.addRow("Inspection scope", self.scope)
        form.addRow("Percent inspected", self.percent)

        self.plan = QTableWidget(0, len(self.PLAN_COLUMNS))
        self.plan.setHorizontalHeaderLabels(self.PLAN_COLUMNS)
        self.plan.horizontalHeader().setSectionResizeMode(3, QHeaderView.ResizeMode.Stretch)
        self.plan.setSelectionBehavior(QAbstractItemView.SelectionBehavior.SelectRows)
        add, remove = QPushButton("Add point"), QPushButton("Remove point")
        add.clicked.connect(lambda: self.add_point())
        remove.clicked.connect(self.remove_selected)
        row = QHBoxLayout()
        row.addWidget(add)
        row.addWidget(remove)
        row.addStretch(1)

        self.error = QLabel()
        self.error.setStyleSheet(f"color: {DANGER};")
        self.error.setWordWrap(True)
        buttons = QDialogButtonBox(
            QDialogButtonBox.StandardButton.Ok | QDialogButtonBox.StandardButton.Cancel
        )
        buttons.accepted.connect(self.accept)
        buttons.rejected.connect(self.reject)
        lay = QVBoxLayout(self)
        lay.addLayout(form)
        lay.addWidget(QLabel("Plan (points to visit, in order)"))
        lay.addWidget(self.plan, 1)
        lay.addLayout(row)
        lay.addWidget(self.error)
        lay.addWidget(buttons)
        self.resize(620, 520)
        self._info: SessionInfo | None = None

    def add_point(self, point: PlanPoint | None = None) -> None:
        r = self.plan.rowCount()
        self.plan.insertRow(r)
        p = point or PlanPoint(self.stage.text().strip() or "1", None, "LE")
        for col, text in ((0, p.stage), (1, "" if p.blade is None else str(p.blade)), (3, p.note)):
            self.plan.setCellWidget(r, col, QLineEdit(text))
        loc = QComboBox()
        loc.addItems(LOCATIONS)
        loc.setCurrentText(p.location)
        self.plan.setCellWidget(r, 2, loc)

    def remove_selected(self) -> None:
        for r in sorted({i.row() for i in self.plan.selectedIndexes()}, reverse=True):
            self.plan.removeRow(r)

    def _cell(self, r: int, c: int) -> str:
        w = self.plan.cellWidget(r, c)
        return w.currentText() if isinstance(w, QComboBox) else w.text()

    def session_info(self) -> SessionInfo:
        """The entered fields, validated (raises InspectionError naming the bad field)."""
        plan = []
        for r in range(self.plan.rowCount()):
            where = f"plan point {r + 1}"
            try:
                plan.append(
                    PlanPoint(
                        self._cell(r, 0).strip(),
                        parse_blade(self._cell(r, 1), where),
                        self._cell(r, 2),
                        self._cell(r, 3).strip(),
                    )
                )
            except InspectionError as exc:
                raise InspectionError(f"{where}: {exc}") from None
        return SessionInfo(
            esn=self.esn.text().strip(),
            module=self.module.currentText().strip(),
            stage=self.stage.text().strip(),
            blade=parse_blade(self.blade.text(), "session"),
            location=self.location.currentText(),
            operator=self.operator.text().strip(),
            plan=tuple(plan),
            engine_model=self.engine_model.text().strip(),
            work_order=self.work_order.text().strip(),
            scope=self.scope.text().strip(),
            percent_inspected=parse_percent(self.percent.text()),
        )

    def accept(self) -> None:
        try:
            self._info = self.session_info()
        except InspectionError as exc:
            self.error.setText(str(exc))
            return
        super().accept()

    @property
    def info(self) -> SessionInfo | None:
        """The accepted fields (None until OK succeeded)."""
        return self._info


def new_session(parent: QWidget | None, store: SessionStore) -> Session | None:
    dlg = SessionDialog(parent)
    if dlg.exec() != QDialog.DialogCode.Accepted or dlg.info is None:
        return None
    return store.create(dlg.info)


# ----------------------------------------------------------------- plan dock
