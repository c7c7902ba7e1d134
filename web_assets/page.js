// The page's title, icon and theme colour. viser's client page hard-codes its own <title>
// and icon and has no setting for them, so the app runs this in each tab (see
// hmc_app/teleop/web_assets.py). It is called with one object:
//   title:      the document title (theme.json "title")
//   faviconUrl: a data: URL of the favicon (theme.json "favicon")
//   themeColor: the brand colour as #rrggbb, for the browser's own chrome
// Running it again (a reconnecting tab) replaces what the last run set.
(config) => {
  document.title = config.title;
  for (const link of document.querySelectorAll("link[rel~='icon']")) {
    link.remove();
  }
  const icon = document.createElement("link");
  icon.rel = "icon";
  icon.type = "image/svg+xml";
  icon.href = config.faviconUrl;
  document.head.appendChild(icon);
  const meta = document.querySelector("meta[name='theme-color']");
  if (meta !== null) {
    meta.content = config.themeColor;
  }
};
