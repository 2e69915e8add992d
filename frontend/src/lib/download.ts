/**
 * Save a Blob as a file: a temporary object URL on a hidden `<a download>` that is clicked once.
 * The URL is revoked a little later (revoking it at once can cancel the download in some browsers).
 */
export function saveBlob(blob: Blob, filename: string, revokeAfterMs = 10_000): void {
  const url = URL.createObjectURL(blob);
  const a = document.createElement("a");
  a.href = url;
  a.download = filename;
  a.rel = "noopener";
  a.style.display = "none";
  document.body.appendChild(a);
  try {
    a.click();
  } finally {
    a.remove();
    setTimeout(() => URL.revokeObjectURL(url), revokeAfterMs);
  }
}
