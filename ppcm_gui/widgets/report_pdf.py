"""The inspection report as PDF, printed with Qt (the HTML report is Qt-free, in ``inspection``).

Qt's rich text cannot draw SVG, so the PDF gets copies of the images with the marks burnt in
(:func:`~ppcm_gui.inspection.report.burn_marks`); the originals stay untouched.
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
from PySide6.QtCore import QBuffer, QByteArray, QIODevice, QMarginsF, QUrl
from PySide6.QtGui import QImage, QPageLayout, QPageSize, QPdfWriter, QTextDocument

from ppcm_gui.core.atomic import write_atomic
from ppcm_gui.inspection.report import (
    Progress,
    ReportItem,
    burn_marks,
    default_path,
    html_text,
    report_html,
)
from ppcm_gui.inspection.session import Session


def write_report_pdf(
    session: Session, path: Path | str | None = None, progress: Progress | None = None
) -> Path:
    """Print the report to PDF with Qt (needs a QGuiApplication); marks are burnt into copies."""
    path = Path(path) if path is not None else default_path(session, ".pdf")
    doc = QTextDocument()
    page_w_px = 640

    def image_html(item: ReportItem) -> str:
        bgr = cv2.imread(str(item.image_path), cv2.IMREAD_COLOR)
        if bgr is None:
            return f'<p class="finding">image missing: {html_text(item.image_path.name)}</p>'
        ok, buf = cv2.imencode(".png", burn_marks(bgr, item.observation.marks))
        qimg = QImage.fromData(buf.tobytes(), "PNG") if ok else QImage()
        name = f"img:{item.record.image}"
        doc.addResource(QTextDocument.ResourceType.ImageResource, QUrl(name), qimg)
        h = math.ceil(page_w_px * bgr.shape[0] / bgr.shape[1])
        return f'<p><img src="{html_text(name)}" width="{page_w_px}" height="{h}"></p>'

    doc.setHtml(report_html(session, image_html, progress))
    buffer = QBuffer()
    data = QByteArray()
    buffer.setData(data)
    buffer.open(QIODevice.OpenModeFlag.WriteOnly)
    writer = QPdfWriter(buffer)
    writer.setPageLayout(
        QPageLayout(
            QPageSize(QPageSize.PageSizeId.A4),
            QPageLayout.Orientation.Portrait,
            QMarginsF(15, 15, 15, 15),
            QPageLayout.Unit.Millimeter,
        )
    )
    writer.setResolution(96)
    doc.setPageSize(writer.pageLayout().paintRectPixels(96).size().toSizeF())
    doc.print_(writer)
    del writer  # flushes the PDF into the buffer
    buffer.close()
    write_atomic(path, bytes(buffer.data()))
    return path
